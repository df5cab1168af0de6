"""yade-lab: a virtual geotechnical laboratory on the YADE discrete element engine.

Only ``yade_lab.engine`` imports YADE; everything else works on plain arrays and files.
"""
__version__ = "0.1.0"


def lab_version() -> str:
    """Lab version plus the git commit when run from a checkout."""
    import os
    import subprocess
    here = os.path.dirname(os.path.abspath(__file__))
    try:
        commit = subprocess.run(["git", "-C", here, "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, timeout=5).stdout.strip()
        dirty = subprocess.run(["git", "-C", here, "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit, dirty = "", ""
    if commit:
        return f"{__version__}+g{commit}{'.dirty' if dirty else ''}"
    return __version__
