"""What a ground-station call raises: the vehicle said no, or nothing answered in time."""


class Refused(RuntimeError):
    """The vehicle refused; ``code`` is its result code (MAV_RESULT, MAV_MISSION_RESULT or HELI_RESULT)."""

    def __init__(self, what: str, code: int, reason: str):
        super().__init__(f"{what} refused: {reason} (result {code})")
        self.code = code


class TimedOut(RuntimeError):
    """No answer within the timeout (in simulated time, with a wall-clock safety limit)."""
