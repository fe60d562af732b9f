"""Process-wide settings for commands that use Warp."""


def quiet_warp() -> None:
    """Keep Warp's start-up banner and the 'no CUDA driver' warning out of command output."""
    import warp as wp

    wp.config.log_level = wp.LOG_ERROR
