"""fieldnav: field trials of a learning spiking-wavefront navigation system on a Jackal."""

import os as _os
import stat as _stat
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
        except RuntimeError:  # no home directory at all: the temporary directory below
            base = ""
    if base and _writable(_Path(base) / "fieldnav" / "numba"):
        return str(_Path(base) / "fieldnav" / "numba")
    # a home that is not the user's (a service account, `sudo -u`): numba would refuse to
    # compile any cached kernel ("cannot cache function ..."), so a per-user temporary one,
    # used only if it is this user's alone (the cache holds pickles numba loads and runs)
    import tempfile

    shared = _Path(tempfile.gettempdir()) / f"fieldnav-numba-{_os.getuid()}"
    try:
        shared.mkdir(mode=0o700, exist_ok=True)
        st = _os.lstat(shared)
    except OSError:
        st = None
    if (st is not None and _stat.S_ISDIR(st.st_mode) and st.st_uid == _os.getuid()
            and not st.st_mode & 0o022):
        return str(shared)
    return tempfile.mkdtemp(prefix="fieldnav-numba-")  # someone else's name: a private one


def _writable(path: _Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return _os.access(path, _os.W_OK | _os.X_OK)


# numba reads this once, when it is first imported; every fieldnav module imports this package
# first, so setting it here is early enough.
if "NUMBA_CACHE_DIR" not in _os.environ:
    _os.environ["NUMBA_CACHE_DIR"] = _numba_cache_dir()
