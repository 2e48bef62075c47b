"""Receiving with a timeout from zenoh: :class:`Inbox` (a zenoh FIFO or ring subscriber) and
:class:`Waker` (ends blocking waits at their deadline).

zenoh's own blocking receive has no timeout and holds off signals. The hot receive of the lockstep loop
blocks inside zenoh all the same (one hand-off per sample) and a per-bus waker thread ends the wait at
its deadline with a session-local sample; the other waits go through a relay thread and a bounded Python
queue. Either way a subscription holds at most ``capacity`` samples: a FIFO subscription that is never
read stops taking samples (its publishers drop them for this process), a ``lossy`` one keeps the newest.
"""

import collections
import queue
import threading
import time

import zenoh

DEFAULT_CAPACITY = 4096
WAKE = b"heli-bus-wake"  # attachment of the local sample that ends a blocking wait at its deadline


def _is_wake(sample) -> bool:
    attachment = sample.attachment
    return attachment is not None and attachment.to_bytes() == WAKE


def _wake_key(key_expr: str) -> str:
    """A concrete key that the subscription's key expression matches."""
    return "/".join("_wake" if chunk in ("*", "**") or "*" in chunk else chunk for chunk in key_expr.split("/"))


class Waker:
    """Ends blocking receives at their deadline: one thread per bus, asleep until the earliest
    deadline, that then puts a wake-up sample (session-local, never on the network) on the key of
    the waiting subscription. The hot receive thus blocks inside zenoh itself (one hand-off per
    sample, no relay thread), and still has a timeout. A wait sets its deadline with two attribute
    writes; the thread is only signalled when a deadline comes earlier than the one it sleeps for."""

    def __init__(self, session):
        self._session = session
        self._inboxes: list[Inbox] = []
        self._event = threading.Event()
        self._lock = threading.Lock()
        self.next_deadline = float("inf")
        self._closed = False
        self._thread: threading.Thread | None = None

    def add(self, inbox: "Inbox") -> None:
        with self._lock:
            self._inboxes.append(inbox)
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="bus-waker", daemon=True)
                self._thread.start()

    def poke(self) -> None:
        self._event.set()

    def _run(self) -> None:
        while not self._closed:
            self._event.clear()  # before the scan: a poke from now on ends the sleep below
            nearest = self._wake_due(time.monotonic())
            if nearest is None:
                return
            self.next_deadline = nearest
            # a wait that began during the scan may have read the old next_deadline and not poked: it is
            # seen now (its deadline and ``waiting`` were written before it read next_deadline)
            if self._due_before(nearest):
                continue
            now = time.monotonic()
            self._event.wait(min(nearest - now, 1.0) if nearest != float("inf") else 1.0)

    def _wake_due(self, now: float) -> float | None:
        """Wake the waits whose deadline has come; the nearest deadline still ahead (None: session closing)."""
        nearest = float("inf")
        with self._lock:
            inboxes = list(self._inboxes)
        for inbox in inboxes:
            if not inbox.waiting:
                continue
            deadline = inbox.deadline
            if deadline > now:
                nearest = min(nearest, deadline)
            elif inbox.woken != inbox.wait_id:
                inbox.woken = inbox.wait_id
                try:
                    self._session.put(
                        inbox.wake_key, b"", attachment=WAKE, allowed_destination=zenoh.Locality.SESSION_LOCAL
                    )
                except zenoh.ZError:  # session closing
                    return None
        return nearest

    def _due_before(self, nearest: float) -> bool:
        """Whether a wait not yet woken ends before ``nearest``."""
        with self._lock:
            inboxes = list(self._inboxes)
        return any(i.waiting and i.woken != i.wait_id and i.deadline < nearest for i in inboxes)

    def close(self) -> None:
        self._closed = True
        self._event.set()
        if self._thread is not None:
            self._thread.join(2.0)


class Inbox:
    """A zenoh FIFO subscriber with a wait that has a timeout and that Ctrl-C can interrupt.

    zenoh's own blocking ``recv()`` has no timeout and holds off signals, so the first
    time someone waits, a daemon thread starts moving samples (in order) from the FIFO
    into a Python queue. Until then ``try_get`` reads the FIFO directly, which is the
    cheapest path for consumers that poll in bulk. That queue holds ``capacity`` samples like
    the channel (an unbounded one would hide a stalled reader): when it is full the relay waits (FIFO: the
    subscription stops taking samples, as an unread channel does) or, for a lossy
    subscription, drops the oldest (``overflowed`` counts them). At most twice ``capacity``
    samples are thus held, the channel's and the queue's.

    A subscriber cannot be undeclared while that thread is blocked in it, so closing
    only marks it; the thread undeclares it on the next sample, or the session's close
    ends it (and :meth:`join` then waits for the thread, which must not be left inside
    zenoh when the interpreter shuts down).
    """

    def __init__(
        self,
        subscriber,
        key_expr: str | None = None,
        waker: Waker | None = None,
        *,
        capacity: int = DEFAULT_CAPACITY,
        lossy: bool = False,
    ):
        self._sub = subscriber
        self._capacity, self._lossy = max(1, capacity), lossy
        self.overflowed = 0  # lossy: samples the relay dropped, oldest first
        self._queue: queue.Queue | None = None
        self._pump_thread: threading.Thread | None = None
        self._closed = False
        # blocking waits (:meth:`wait`)
        self._waker = waker
        self.wake_key = None if key_expr is None else _wake_key(key_expr)
        self.waiting = False
        self.deadline = 0.0
        self.wait_id = 0
        self.woken = 0
        self._registered = False

    def try_get(self):
        if self._closed:
            return None
        if self._queue is not None:
            try:
                return self._queue.get_nowait()
            except queue.Empty:
                return None
        try:
            while (sample := self._sub.try_recv()) is not None and _is_wake(sample):
                pass  # a wake-up that came after its wait had ended
            return sample
        except zenoh.ZError:
            return None

    def wait(self, timeout: float):
        """The next sample, blocking in zenoh's own receive in this thread; None after ``timeout``
        seconds. Cheaper than :meth:`get` (no relay thread); needs a bus waker, and is not
        interruptible by Ctrl-C before the timeout. Do not mix with :meth:`get` on one inbox."""
        sample = self.try_get()
        if sample is not None or self._closed or timeout <= 0:
            return sample
        if self._waker is None or self._queue is not None:
            return self.get(timeout)
        if not self._registered:
            self._registered = True
            self._waker.add(self)
        deadline = time.monotonic() + timeout
        self.wait_id += 1
        self.deadline = deadline
        self.waiting = True
        if deadline < self._waker.next_deadline:
            self._waker.poke()
        try:
            while True:
                try:
                    sample = self._sub.recv()
                except zenoh.ZError:
                    return None
                if not _is_wake(sample):
                    return sample
                if time.monotonic() >= deadline:
                    return None
        finally:
            self.waiting = False

    def get(self, timeout: float | None):
        sample = self.try_get()
        if sample is not None or timeout == 0 or self._closed:
            return sample
        if self._queue is None:
            self._queue = queue.Queue(self._capacity)
            self._pump_thread = threading.Thread(target=self._pump, name="bus-inbox", daemon=True)
            self._pump_thread.start()
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def _pump(self):
        while not self._closed:
            try:
                sample = self._sub.recv()
            except zenoh.ZError:  # subscriber or session closed
                return
            if not _is_wake(sample):
                self._hand_over(sample)
        self._undeclare()

    def _hand_over(self, sample) -> None:
        q = self._queue
        if self._lossy:
            while True:
                try:
                    q.put_nowait(sample)
                    return
                except queue.Full:
                    try:
                        q.get_nowait()
                        self.overflowed += 1
                    except queue.Empty:
                        pass
        while not self._closed:  # FIFO: wait for the reader, as the channel does
            try:
                q.put(sample, timeout=0.2)
                return
            except queue.Full:
                continue

    def _undeclare(self):
        try:
            self._sub.undeclare()
        except (zenoh.ZError, RuntimeError):
            pass

    def close(self):
        if self._closed:
            return
        self._closed = True
        if self._pump_thread is None:
            self._undeclare()

    @property
    def finished(self) -> bool:
        return self._closed and (self._pump_thread is None or not self._pump_thread.is_alive())

    def join(self, timeout: float = 2.0):
        if self._pump_thread is not None:
            self._pump_thread.join(timeout)


class MergedInbox:
    """Several zenoh subscribers (one per key) feeding one FIFO in the order their samples arrived, with the
    :class:`Inbox` interface. Each sample is handed over in zenoh's network thread (a callback, not a
    channel): zenoh processes one link's samples one after the other, so a sender's samples keep its order
    across the keys, which separate channels would lose. Holds at most ``capacity`` samples: once full, the
    network thread waits for the reader, as a full FIFO channel makes it do (the subscription stops taking
    samples); ``lossy``, the oldest is dropped instead (``overflowed``)."""

    def __init__(self, declare, keys, *, capacity: int = DEFAULT_CAPACITY, lossy: bool = False):
        self._capacity, self._lossy = max(1, capacity), lossy
        self._items: collections.deque = collections.deque()
        self._ready = threading.Condition()
        self._closed = False
        self.overflowed = 0
        handler = zenoh.handlers.Callback(self._push, indirect=False)
        self._subs = [declare(key, handler) for key in keys]

    def _push(self, sample) -> None:
        with self._ready:
            while len(self._items) >= self._capacity and not self._closed:
                if self._lossy:
                    self._items.popleft()
                    self.overflowed += 1
                    break
                self._ready.wait(0.2)
            if self._closed:
                return
            self._items.append(sample)
            self._ready.notify_all()

    def try_get(self):
        with self._ready:
            if self._closed or not self._items:
                return None
            sample = self._items.popleft()
            self._ready.notify_all()  # room again for a network thread that waits for it
            return sample

    def get(self, timeout: float | None):
        with self._ready:
            if timeout is None:
                while not self._items and not self._closed:
                    self._ready.wait(1.0)
            elif timeout > 0 and not self._items:
                self._ready.wait_for(lambda: self._items or self._closed, timeout)
        return self.try_get()

    wait = get  # the reader blocks on the condition either way: no waker needed

    def close(self) -> None:
        with self._ready:
            if self._closed:
                return
            self._closed = True
            self._items.clear()
            self._ready.notify_all()
        for sub in self._subs:
            try:
                sub.undeclare()
            except (zenoh.ZError, RuntimeError):
                pass

    @property
    def finished(self) -> bool:
        return self._closed

    def join(self, timeout: float = 2.0) -> None:
        pass  # no thread of its own
