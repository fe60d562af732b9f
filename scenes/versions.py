"""Installed package versions, in one place: what a fit, a sweep record, a stage and a bench
report say made them (`importlib.metadata`; "unknown" for a package that is not installed)."""

from importlib.metadata import PackageNotFoundError, version

#: The packages whose versions decide a fit's result (written into the fit and keying its cache).
FIT_PACKAGES = ("anatomorph", "musclemimic-models", "warp-lang", "mujoco", "numpy")


def package_version(name: str) -> str:
    """The installed version of the distribution `name`, or "unknown"."""
    try:
        return version(name)
    except PackageNotFoundError:
        return "unknown"


def anatomorph_version() -> str:
    """The installed anatomorph version, or "unknown"."""
    return package_version("anatomorph")


def package_versions(names=FIT_PACKAGES) -> dict[str, str]:
    """{distribution: installed version or "unknown"} for each of `names`, in that order."""
    return {name: package_version(name) for name in names}
