"""helisitl/core/jit.py's entry: a compiled function's own entry point for the types of the loop's buffers gives
what the dispatcher gives, refuses an array of another dtype, and is the plain function without numba."""

import numpy as np
import pytest

from autopilot import plugins
from autopilot.laws import gains as gains_mod
from autopilot.laws.controller import REF_SIZE
from helisitl.core import jit
from helisitl.core.frame_bytes import pack_v2
from helisitl.protocol.array_frames import ArrayPacker
from helisitl.protocol.frames import FrameEncoder


def test_the_entry_point_computes_what_the_dispatcher_does():
    packer = ArrayPacker(FrameEncoder(7, 1).packer("HELI_SIM_TRUTH"))
    packer.values[:] = np.linspace(0.0, 5.0, packer.values.size) ** 3  # (the stamp first: a whole 0)
    args = (packer.values, packer._types, np.zeros(80, dtype=np.uint8), np.zeros(8, dtype=np.uint8), 9, 7, 1,
            packer._msgid, packer._extra)  # fmt: skip
    by_entry = jit.entry(pack_v2, *args)
    out_dispatched, out_entry = np.zeros(80, dtype=np.uint8), np.zeros(80, dtype=np.uint8)
    n = pack_v2(args[0], args[1], out_dispatched, *args[3:])
    assert by_entry(args[0], args[1], out_entry, *args[3:]) == n > 0
    assert out_entry.tobytes() == out_dispatched.tobytes()


@pytest.mark.skipif(not jit.JIT_ENABLED, reason="the entry point of compiled code")
def test_an_array_of_another_dtype_is_refused():
    packer = ArrayPacker(FrameEncoder(7, 1).packer("HELI_SIM_TRUTH"))
    by_entry = jit.entry(pack_v2, packer.values, packer._types, packer._buf, packer._scratch, 0, 7, 1, 2, 3)
    with pytest.raises(TypeError):
        by_entry(packer.values.astype(np.float32), packer._types, packer._buf, packer._scratch, 0, 7, 1, 2, 3)


def test_without_numba_the_entry_is_the_function_itself(monkeypatch):
    monkeypatch.setattr(jit, "JIT_ENABLED", False)
    assert jit.entry(plugins.builtin_step, 1, 2) is plugins.builtin_step


def test_a_new_gains_object_is_flown_by_the_shipped_step():
    """BuiltinLaw binds its compiled step per gains object: new gains (a PARAM_SET's) change the command at once."""
    law = plugins.BuiltinLaw(plugins.resolve("proposed"))
    g = gains_mod.from_mapping({})
    meas, refs = np.zeros(12), np.zeros(REF_SIZE)
    refs[4:10], refs[10:16] = -10.0, 10.0
    refs[2] = 1.0  # (a desired point above: a thrust beyond the weight)
    law.step(0.0, meas, refs, 0.004, True, g)
    first = law.cmd.copy()
    law.step(0.0, meas, refs, 0.004, True, gains_mod.from_mapping({}))  # equal gains, a new object
    np.testing.assert_array_equal(law.cmd, first)
    law.step(0.0, meas, refs, 0.004, True, g._replace(mass=2.0 * g.mass))
    assert law.cmd[0] != first[0]
