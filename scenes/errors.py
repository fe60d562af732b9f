"""Error types for bad input. The CLI prints any `InputError` as one line and exits non-zero."""


class InputError(Exception):
    """Bad user input: the message names the file, the line or field, and what was expected."""


class BVHError(InputError):
    """A malformed BVH file; the message carries the file name and line number."""


class SkinError(InputError):
    """A skin mesh or skeleton JSON that cannot be used (empty, not watertight, bad joints)."""
