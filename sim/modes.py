"""The drive modes (`sim.drive.drive`): kinematic playback of the clip, or mocap-tracking
physics. In a module of their own, without imports, so that the command line offers them
without loading the physics."""

from scenes.errors import InputError

#: Every drive mode, the default first.
MODES = ("kinematic", "tracked")


def check_mode(mode: str) -> str:
    """`mode` if it is one of `MODES`, else InputError naming the option."""
    if mode not in MODES:
        raise InputError(f"--mode {mode!r}: expected {' or '.join(MODES)}")
    return mode
