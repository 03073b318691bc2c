"""fieldnav: field trials of a learning spiking-wavefront navigation system on a Jackal."""

import os as _os
from pathlib import Path as _Path

__version__ = "0.1.0"


def _numba_cache_dir() -> str:
    """Where numba's ``cache=True`` kernels go: a per-user cache, never the installed package.

    Left to itself numba writes its cache into ``__pycache__`` beside the source, i.e. into
    site-packages; ``pip uninstall`` does not know those files, and the orphaned directory then
    shadows a later editable install (issue 11).  A user's own ``NUMBA_CACHE_DIR`` wins.
    """
    base = _os.environ.get("XDG_CACHE_HOME")
    if not base:
        try:
            base = str(_Path.home() / ".cache")
        except RuntimeError:  # no home directory at all: the system's temporary directory
            import tempfile

            base = tempfile.gettempdir()
    return str(_Path(base) / "fieldnav" / "numba")


# numba reads this once, when it is first imported; every fieldnav module imports this package
# first, so setting it here is early enough.
_os.environ.setdefault("NUMBA_CACHE_DIR", _numba_cache_dir())
