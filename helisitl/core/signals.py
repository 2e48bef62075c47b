"""Signals (contract of ARCHITECTURE.md): ``c + sum_i a_i*sin(w_i*t + p_i)``.

Humans write them as text, e.g. ``14 + 1*sin(0.1*t)`` or ``3 + 0.6*cos(0.02*t) - 1*sin(0.2*t)``;
``cos(x)`` is ``sin(x + pi/2)``. The parser is a small hand-written tokenizer and grammar,
never ``eval``. A parsed signal is a row of ``SIGNAL_WIDTH`` floats
``[c, n, a1, w1, p1, a2, w2, p2, a3, w3, p3]`` so that the compiled core can evaluate it and
the wire (HELI_BOUNDARY / HELI_TRAJECTORY, doubles) can carry it exactly.

Grammar (whitespace free)::

    signal := term (('+'|'-') term)*        a leading sign is allowed
    term   := number | [number '*'] trig
    trig   := ('sin'|'cos') '(' [number '*'] 't' [('+'|'-') number] ')'

Angles (``scale``): scenario files and the CLI give angles in degrees; ``parse(text,
scale=pi/180)`` scales the constant and amplitudes (frequencies and phases stay in rad/s, rad).

Limits (so that a hostile reference fails clearly): every coefficient finite, ``|c| + sum |a_i| <= MAX_MAGNITUDE``
(no value of the signal beyond it, so nothing overflows), ``|w_i| <= MAX_FREQUENCY`` rad/s (slow enough for the
controller to follow and for any sampling rate the stack uses) and ``|p_i| <= MAX_PHASE`` rad. A
:class:`Signal` cannot be built outside them; :func:`limits_problem` checks wire rows the same way.

Ranges are exact, never sampled: :func:`value_range` merges the sinusoids of equal frequency into
one (phasor sum), turns a zero-frequency term into the constant ``a sin(p)`` and returns
``c -+ sum |A_k|``. With one frequency that is the exact minimum and maximum; with several, the
infimum and supremum over all t when the frequencies are rationally independent (the sum comes
arbitrarily close to them), and a conservative bound otherwise. There are no other kinds of term
(no ramps or steps): the grammar has constants and sinusoids only.

No numba here, so that a ground station can parse signals without the compiled cores: the
compiled evaluation the hot path uses is :mod:`helisitl.core.signal_eval` (the same arithmetic
in the same order as :func:`value_at`).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

MAX_TERMS = 3
SIGNAL_WIDTH = 2 + 3 * MAX_TERMS
HALF_PI = math.pi / 2
MAX_MAGNITUDE = 1e6  # |c| + sum |a_i| (m, rad, m/s^2, rad/s^2): far beyond any flight, far below overflow
MAX_FREQUENCY = 10.0  # rad/s (1.6 Hz): above every shipped signal (<= 0.7 rad/s), 150 frames a period at 250 Hz
MAX_PHASE = 1e6  # rad


class SignalError(ValueError):
    """A signal text that does not follow the grammar; the message says where."""


@dataclass(frozen=True)
class Signal:
    """c + sum a_i sin(w_i t + p_i); ``terms`` holds (a, w, p) triples."""

    c: float
    terms: tuple[tuple[float, float, float], ...] = ()

    def __post_init__(self):
        if len(self.terms) > MAX_TERMS:
            raise SignalError(f"at most {MAX_TERMS} sinusoids are supported, got {len(self.terms)}")
        problem = limits_problem(self.c, self.terms)
        if problem:
            raise SignalError(problem)

    def row(self) -> np.ndarray:
        out = np.zeros(SIGNAL_WIDTH)
        out[0] = self.c
        out[1] = len(self.terms)
        for i, (a, w, p) in enumerate(self.terms):
            out[2 + 3 * i : 5 + 3 * i] = (a, w, p)
        return out

    @classmethod
    def from_row(cls, row) -> Signal:
        n = int(row[1])
        return cls(float(row[0]), tuple(tuple(float(v) for v in row[2 + 3 * i : 5 + 3 * i]) for i in range(n)))

    def __call__(self, t: float) -> float:
        return value_at(self.row(), t)

    def extent(self) -> tuple[float, float]:
        """Lowest and highest value over all t (:func:`value_range`)."""
        return value_range(self.c, self.terms)

    def minus(self, other: Signal) -> tuple[float, tuple]:
        """``self - other`` as (constant, terms): up to twice MAX_TERMS sinusoids, for :func:`value_range`."""
        return self.c - other.c, self.terms + tuple((-a, w, p) for a, w, p in other.terms)

    def scaled(self, k: float) -> Signal:
        return Signal(self.c * k, tuple((a * k, w, p) for a, w, p in self.terms))

    def text(self, scale: float = 1.0) -> str:
        """Render back to the text form (``parse(s.text()) == s`` up to float repr)."""
        parts = [repr(self.c / scale)]
        for a, w, p in self.terms:
            sign = "-" if a < 0 else "+"
            phase = f" + {p!r}" if p > 0 else (f" - {-p!r}" if p < 0 else "")
            parts.append(f"{sign} {abs(a) / scale!r}*sin({w!r}*t{phase})")
        return " ".join(parts)


_TOKEN = re.compile(r"\s*(?:(\d+\.?\d*(?:[eE][+-]?\d+)?|\.\d+(?:[eE][+-]?\d+)?)|(sin|cos|t|pi)|([-+*()]))")


def _tokenize(text: str) -> list[str]:
    tokens, pos = [], 0
    text = text.strip()
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if not m or m.end() == pos:
            raise SignalError(f"unexpected character {text[pos]!r} at position {pos} in {text!r}")
        tokens.append(m.group(m.lastindex))
        pos = m.end()
    return tokens


class _Parser:
    def __init__(self, text: str):
        self.text = text
        self.tokens = _tokenize(text)
        self.i = 0

    def peek(self):
        return self.tokens[self.i] if self.i < len(self.tokens) else None

    def take(self, expected=None):
        tok = self.peek()
        if tok is None or (expected is not None and tok != expected):
            want = f"{expected!r}" if expected else "more input"
            raise SignalError(f"expected {want} but found {tok!r} in {self.text!r}")
        self.i += 1
        return tok

    def number(self) -> float:
        tok = self.take()
        if tok == "pi":
            return math.pi
        try:
            return float(tok)
        except ValueError:
            raise SignalError(f"expected a number but found {tok!r} in {self.text!r}") from None

    def is_number(self, tok) -> bool:
        return tok is not None and (tok == "pi" or tok[0].isdigit() or tok[0] == ".")

    def trig(self, amplitude: float) -> tuple[float, float, float]:
        func = self.take()
        self.take("(")
        w = 1.0
        if self.is_number(self.peek()):
            w = self.number()
            self.take("*")
        self.take("t")
        p = 0.0
        if self.peek() in ("+", "-"):
            sign = 1.0 if self.take() == "+" else -1.0
            p = sign * self.number()
        self.take(")")
        if func == "cos":
            p += HALF_PI
        return (amplitude, w, p)

    def parse(self) -> Signal:
        c, terms = 0.0, []
        sign = 1.0
        if self.peek() in ("+", "-"):
            sign = 1.0 if self.take() == "+" else -1.0
        while True:
            tok = self.peek()
            if tok in ("sin", "cos"):
                terms.append(self.trig(sign))
            elif self.is_number(tok):
                value = sign * self.number()
                if self.peek() == "*":
                    self.take("*")
                    if self.peek() not in ("sin", "cos"):
                        raise SignalError(f"'*' must be followed by sin or cos in {self.text!r}")
                    terms.append(self.trig(value))
                else:
                    c += value
            else:
                raise SignalError(f"expected a number, sin or cos but found {tok!r} in {self.text!r}")
            nxt = self.peek()
            if nxt is None:
                break
            if nxt not in ("+", "-"):
                raise SignalError(f"expected '+' or '-' but found {nxt!r} in {self.text!r}")
            sign = 1.0 if self.take() == "+" else -1.0
        return Signal(c, tuple(terms))


def parse(text: str | float | int, scale: float = 1.0) -> Signal:
    """Parse signal text (or a bare number) into a :class:`Signal`, scaling its values."""
    if isinstance(text, bool):
        raise SignalError("a signal must be text or a number, not a boolean")
    if isinstance(text, int | float):
        return Signal(float(text)).scaled(scale)
    if not isinstance(text, str):
        raise SignalError(f"a signal must be text or a number, not {type(text).__name__}")
    if not text.strip():
        raise SignalError("empty signal")
    return _Parser(text).parse().scaled(scale)


def limits_problem(c: float, terms) -> str | None:
    """Why ``c + sum a sin(w t + p)`` is outside the limits above (a sentence), or None."""
    values = [c] + [v for term in terms for v in term]
    if not all(math.isfinite(v) for v in values):
        return "signal coefficients must be finite"
    return magnitude_problem(c, terms) or frequency_problem(terms)


def magnitude_problem(c: float, terms) -> str | None:
    """Why the values of a finite signal could exceed MAX_MAGNITUDE, or None."""
    magnitude = abs(c) + sum(abs(a) for a, _, _ in terms)
    if not magnitude <= MAX_MAGNITUDE:
        return f"|c| + sum |a| = {magnitude:g} is beyond the limit of {MAX_MAGNITUDE:g}"
    return None


def frequency_problem(terms) -> str | None:
    """Why a finite signal's frequencies or phases are out of their limits, or None."""
    for _, w, p in terms:
        if abs(w) > MAX_FREQUENCY:
            return f"frequency {w:g} rad/s is beyond the limit of {MAX_FREQUENCY:g} rad/s"
        if abs(p) > MAX_PHASE:
            return f"phase {p:g} rad is beyond the limit of {MAX_PHASE:g} rad"
    return None


def value_range(c: float, terms) -> tuple[float, float]:
    """(inf, sup) over all t of ``c + sum a sin(w t + p)`` (finite coefficients), without sampling.

    a sin(w t + p) is the imaginary part of a e^(ip) e^(iwt): the terms of one frequency add as
    phasors into a single sinusoid of amplitude |sum a e^(ip)| (so an upper bound minus a lower bound
    with the same frequency, or two terms that cancel, come out exact); sin(-w t + p) = -sin(w t - p)."""
    phasors: dict[float, complex] = {}
    for a, w, p in terms:
        if w == 0.0:
            c += a * math.sin(p)
            continue
        if w < 0.0:
            a, w, p = -a, -w, -p
        phasors[w] = phasors.get(w, 0j) + a * complex(math.cos(p), math.sin(p))
    spread = sum(abs(z) for z in phasors.values())
    return c - spread, c + spread


def value_at(row, t: float) -> float:
    """Value of the signal row at time t, in plain Python (checks, ground station, tests)."""
    value = row[0]
    for i in range(int(row[1])):
        value += row[2 + 3 * i] * math.sin(row[3 + 3 * i] * t + row[4 + 3 * i])
    return float(value)
