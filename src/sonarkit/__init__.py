"""sonarkit: sonar recordings to the features and maps an underwater vehicle navigates by."""

__version__ = "0.1.0"


def _ensure_numba_cache_dir() -> None:
    """Give numba's ``cache=True`` a writable cache folder when it would find none.

    numba caches compiled functions in ``NUMBA_CACHE_DIR`` when it is set and writable, else
    in the ``__pycache__`` folder beside the source, else in the user's cache folder
    (``$XDG_CACHE_HOME/numba`` or ``~/.cache/numba``). When none of them is writable (a system
    install with a read-only package folder run by a user whose ``$HOME`` is not writable, a
    container user) every ``cache=True`` function raises "cannot cache function ...: no locator
    available" when it is defined. Then this sets ``NUMBA_CACHE_DIR`` to a per-user folder in
    the temporary directory (``sonarkit-numba-cache-<uid>``, mode 0700), or ``/dev/shm``, before
    numba is imported; if numba was imported already its configuration is updated too. When no
    folder at all can be written it sets ``SONARKIT_NUMBA_NO_CACHE=1`` and
    :func:`sonarkit.core.jit.njit` compiles without the cache. It does not import numba and costs
    a few ``stat`` calls.
    """
    import os

    def can_write(path: str) -> bool:
        """Could a folder be created at ``path`` (or files in it when it exists)?"""
        p = os.path.abspath(path)
        while not os.path.exists(p):
            parent = os.path.dirname(p)
            if parent == p:
                return False
            p = parent
        return os.path.isdir(p) and os.access(p, os.W_OK | os.X_OK)

    env = os.environ.get("NUMBA_CACHE_DIR", "")
    if env and can_write(env):
        return
    here = os.path.dirname(os.path.abspath(__file__))
    if can_write(os.path.join(here, "msis", "__pycache__")):
        return
    xdg = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    if can_write(os.path.join(xdg, "numba")):
        return
    import tempfile

    uid = os.getuid() if hasattr(os, "getuid") else "user"
    try:
        tmp = tempfile.gettempdir()
    except OSError:                       # no usable temporary folder at all: the next ones, or no cache
        tmp = None
    for root in (r for r in (tmp, "/dev/shm") if r):
        folder = os.path.join(root, f"sonarkit-numba-cache-{uid}")
        try:
            os.makedirs(folder, mode=0o700, exist_ok=True)
            st = os.stat(folder)
            if hasattr(os, "getuid") and st.st_uid != os.getuid():
                continue                      # someone else's folder: do not load their code
            tempfile.TemporaryFile(dir=folder).close()
        except OSError:
            continue
        os.environ["NUMBA_CACHE_DIR"] = folder
        import sys

        cfg = sys.modules.get("numba.core.config")
        if cfg is not None:                   # numba imported before sonarkit
            cfg.CACHE_DIR = folder
        return
    # nothing writable anywhere: compile without the cache (sonarkit.core.jit reads this)
    os.environ["SONARKIT_NUMBA_NO_CACHE"] = "1"


_ensure_numba_cache_dir()
