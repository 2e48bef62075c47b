"""STATUSTEXT frames joined into whole texts: MAVLink 2 splits a text longer than one frame into chunks
sharing an id, and a ground station shows the text, not its pieces."""

from helisitl.protocol.constants import STATUSTEXT_LEN

MAX_PENDING_TEXTS = 16  # chunked STATUSTEXTs being joined at once (a lost last chunk is forgotten)


class TextAssembler:
    """Whole texts from STATUSTEXT frames: a frame with id 0 is a text of its own; frames sharing a
    nonzero id are chunks (by chunk_seq), and a chunk shorter than the field (a null) is the last."""

    def __init__(self):
        self._pending: dict[int, dict[int, bytes]] = {}

    def add(self, msg) -> str | None:
        """The text ``msg`` completes, or None while chunks are missing."""
        raw = bytes(getattr(msg, "_text_raw", msg.text.encode())).split(b"\0", 1)[0]
        text_id = getattr(msg, "id", 0)
        if not text_id:
            return raw.decode(errors="replace")
        parts = self._pending.pop(text_id, {})  # re-inserted: the dict's order is the age
        parts[msg.chunk_seq] = raw
        if len(raw) < STATUSTEXT_LEN:
            return b"".join(parts[k] for k in sorted(parts)).decode(errors="replace")
        self._pending[text_id] = parts
        while len(self._pending) > MAX_PENDING_TEXTS:
            del self._pending[next(iter(self._pending))]
        return None
