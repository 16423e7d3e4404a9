"""A base revision of warpdeform installed into a temporary folder, to run beside the current code.

Used by ``check_behaviour.py`` (baked points before / after) and ``against_base.py`` (bench ratios in
one run). Standard library only, so it works whatever state the current package is in.

The base is *installed*, not imported from its source tree: the source maps ``kernels/`` to
``warpdeform.kernels`` through setuptools' package-dir, so ``import warpdeform`` from a checkout has no
kernels. Steps: ``git worktree add --detach`` of the revision into a temporary folder, then
``pip install --no-deps --target TMP/site`` (without build isolation first, then with it, then, if
pip cannot build at all, a copy of the packages that the revision's pyproject.toml lists, laid out as
setuptools would). A subprocess with :meth:`BaseRevision.env` imports the base; one with
:func:`current_env` imports the current environment's install. Both run with ``PYTHONSAFEPATH=1`` and
should be started from a folder outside the checkout (:func:`scratch_dir`), so that no source folder
named ``warpdeform/`` shadows the install.

    with BaseRevision("issue8-start") as base:
        subprocess.run([sys.executable, "-m", "warpdeform", ...], env=base.env(), cwd=some_temp_dir)

:func:`open_side` gives either that or :class:`CurrentCode` (the working tree as installed in this
environment), so a script can also pit two revisions against each other (``--current REV``), e.g. a
commit against the base while others have uncommitted work in the checkout.
"""

from __future__ import annotations

import fnmatch
import json
import os
import shutil
import subprocess
import sys
import tempfile

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
"""Root of the checkout this file belongs to (the current code)."""

DEFAULT_BASE = "issue8-start"

_PROBE = (
    "import json, warpdeform, warpdeform.kernels; "
    "print(json.dumps({'package': warpdeform.__file__, 'kernels': warpdeform.kernels.__file__}))"
)


def _git(*args: str, cwd: str = REPO) -> str:
    # GIT_OPTIONAL_LOCKS=0: `git status` must not refresh the index of a checkout others are editing.
    env = {**os.environ, "GIT_OPTIONAL_LOCKS": "0"}
    result = subprocess.run(["git", *args], cwd=cwd, env=env, capture_output=True, text=True)
    if result.returncode:
        raise RuntimeError(f"git {' '.join(args)}: {result.stderr.strip() or result.stdout.strip()}")
    return result.stdout.strip()


def describe_current() -> str:
    """``HEAD`` commit of the checkout, with ``+ uncommitted changes`` when the working tree differs."""
    head = _git("rev-parse", "--short", "HEAD")
    dirty = _git("status", "--porcelain", "--untracked-files=normal")
    return f"{head} + uncommitted changes" if dirty else head


def _clean_pythonpath() -> list[str]:
    """PYTHONPATH entries of this environment, less any that point into the checkout."""
    entries = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
    return [p for p in entries if not os.path.abspath(p).startswith(REPO + os.sep) and os.path.abspath(p) != REPO]


def current_env(extra: dict | None = None) -> dict:
    """Environment for a subprocess that imports the current code (this interpreter's install)."""
    env = {**os.environ, "PYTHONSAFEPATH": "1", **(extra or {})}
    path = _clean_pythonpath()
    if path:
        env["PYTHONPATH"] = os.pathsep.join(path)
    else:
        env.pop("PYTHONPATH", None)
    return env


def default_assets_folder() -> str:
    """``$WARPDEFORM_ASSETS`` made absolute, else ``../shared/assets`` beside the checkout."""
    folder = os.environ.get("WARPDEFORM_ASSETS")
    return os.path.abspath(folder) if folder else os.path.normpath(os.path.join(REPO, "..", "shared", "assets"))


IMPORT_FAILURES = ("ImportError", "ModuleNotFoundError", "SyntaxError", "IndentationError", "NameError",
                   "AttributeError: module 'warpdeform")
"""Last stderr lines that mean the code was caught mid-edit (others move modules while we run)."""


def run_retrying(command: list[str], *, env: dict, cwd: str, import_retries: int = 0, wait: float = 30.0,
                 log=None, label: str = "") -> tuple[subprocess.CompletedProcess, float, int]:
    """``subprocess.run`` (text, captured); a failure whose last stderr line starts with one of
    :data:`IMPORT_FAILURES` is retried ``import_retries`` times, ``wait`` seconds apart.
    Returns the result, the wall seconds of the last attempt and the number of retries."""
    import time

    retried = 0
    while True:
        started = time.perf_counter()
        result = subprocess.run(command, env=env, cwd=cwd, capture_output=True, text=True)
        seconds = time.perf_counter() - started
        lines = result.stderr.strip().splitlines()
        if not (result.returncode and retried < import_retries and lines and lines[-1].startswith(IMPORT_FAILURES)):
            return result, seconds, retried
        retried += 1
        if log:
            log(f"# {label}: {lines[-1]}; retrying in {wait:.0f} s ({retried}/{import_retries})")
        time.sleep(wait)


def scratch_dir(prefix: str = "warpdeform-") -> str:
    """A new temporary folder outside the checkout (the caller removes it)."""
    return tempfile.mkdtemp(prefix=prefix)


def probe_import(env: dict, cwd: str, python: str = sys.executable) -> dict:
    """Where ``warpdeform`` and ``warpdeform.kernels`` come from in a subprocess with ``env``."""
    result = subprocess.run([python, "-c", _PROBE], env=env, cwd=cwd, capture_output=True, text=True)
    if result.returncode:
        tail = (result.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise RuntimeError(f"warpdeform does not import: {tail}")
    return json.loads(result.stdout.strip().splitlines()[-1])


class BaseRevision:
    """``rev`` checked out in a temporary git worktree and installed into ``TMP/site``.

    A context manager: ``__enter__`` builds it, ``__exit__`` removes the worktree and the folder
    (unless ``keep``). Attributes once entered: ``rev``, ``commit`` (full hash), ``worktree`` (the
    revision's source, e.g. its bench/ scripts), ``site`` (the install), ``how`` (how it was installed).
    """

    def __init__(self, rev: str = DEFAULT_BASE, *, keep: bool = False, python: str = sys.executable,
                 log=None):
        self.rev = rev
        self.keep = keep
        self.python = python
        self.log = log or (lambda message: print(message, file=sys.stderr, flush=True))
        self.folder = self.worktree = self.site = self.commit = self.how = None
        self._worktree_added = False

    # -- building ---------------------------------------------------------------------------------

    def __enter__(self) -> BaseRevision:
        try:
            self.commit = _git("rev-parse", "--verify", f"{self.rev}^{{commit}}")
            self.folder = tempfile.mkdtemp(prefix="warpdeform-base-")
            self.worktree = os.path.join(self.folder, "src")
            self.site = os.path.join(self.folder, "site")
            self.log(f"# {self.rev} ({self.commit[:7]}): worktree and install in {self.folder}")
            _git("worktree", "add", "--detach", self.worktree, self.commit)
            self._worktree_added = True
            self.how = self._install()
            found = probe_import(self.env(), self.folder, self.python)
            if not os.path.abspath(found["package"]).startswith(self.site + os.sep) or \
                    not os.path.abspath(found["kernels"]).startswith(self.site + os.sep):
                raise RuntimeError(f"the base install is shadowed: warpdeform from {found['package']}, "
                                   f"kernels from {found['kernels']}")
        except BaseException:
            self.close()
            raise
        return self

    def _install(self) -> str:
        base_cmd = [self.python, "-m", "pip", "install", "--no-deps", "--no-compile", "--quiet",
                    "--disable-pip-version-check", "--target", self.site, self.worktree]
        errors = []
        for extra, how in ((["--no-build-isolation"], "pip --no-build-isolation"),
                           (["--retries", "1", "--timeout", "20"], "pip (build isolation)")):
            shutil.rmtree(self.site, ignore_errors=True)
            result = subprocess.run([*base_cmd[:4], *extra, *base_cmd[4:]], cwd=self.folder,
                                    capture_output=True, text=True)
            if result.returncode == 0:
                return how
            errors.append(f"{how}: {(result.stderr.strip().splitlines() or ['?'])[-1]}")
        # pip could not build (old setuptools and no index): lay the packages out as setuptools would.
        try:
            self._copy_packages()
        except Exception as error:
            errors.append(f"copy from pyproject.toml: {error}")
            raise RuntimeError("cannot install the base: " + "; ".join(errors)) from None
        self.log("# pip could not install the base (" + "; ".join(errors) + "); copied its packages instead")
        return "copy of pyproject.toml's packages"

    def _copy_packages(self) -> None:
        import tomllib

        with open(os.path.join(self.worktree, "pyproject.toml"), "rb") as handle:
            tool = tomllib.load(handle)["tool"]["setuptools"]
        package_dir = tool.get("package-dir", {})
        data = tool.get("package-data", {})
        shutil.rmtree(self.site, ignore_errors=True)
        for package in tool["packages"]:
            # setuptools: a package's source is its own package-dir entry, else its parent's + name.
            parts = package.split(".")
            source = None
            for cut in range(len(parts), 0, -1):
                prefix = ".".join(parts[:cut])
                if prefix in package_dir:
                    source = os.path.join(self.worktree, package_dir[prefix], *parts[cut:])
                    break
            if source is None:
                source = os.path.join(self.worktree, package_dir.get("", ""), *parts)
            target = os.path.join(self.site, *parts)
            os.makedirs(target, exist_ok=True)
            patterns = ["*.py", *data.get(package, [])]
            for name in os.listdir(source):
                if os.path.isfile(os.path.join(source, name)) and any(fnmatch.fnmatch(name, p) for p in patterns):
                    shutil.copy2(os.path.join(source, name), os.path.join(target, name))

    # -- using ------------------------------------------------------------------------------------

    @property
    def root(self) -> str:
        """Source tree of the revision (its bench/ scripts, usd_examples/)."""
        return self.worktree

    @property
    def description(self) -> str:
        return f"{self.rev} = {self.commit[:7]} (installed by {self.how})"

    def env(self, extra: dict | None = None) -> dict:
        """Environment for a subprocess that imports the base (its install first on the path)."""
        env = {**os.environ, "PYTHONSAFEPATH": "1", **(extra or {})}
        env["PYTHONPATH"] = os.pathsep.join([self.site, *_clean_pythonpath()])
        return env

    def close(self) -> None:
        if self.keep and self.folder:
            self.log(f"# kept the base worktree and install in {self.folder} "
                     f"(remove with: git worktree remove --force {self.worktree})")
            return
        if self._worktree_added:
            try:
                _git("worktree", "remove", "--force", self.worktree)
            except RuntimeError as error:
                self.log(f"# {error}")
            self._worktree_added = False
        if self.folder:
            shutil.rmtree(self.folder, ignore_errors=True)

    def __exit__(self, *exc) -> None:
        self.close()


class CurrentCode:
    """The current code as a side like :class:`BaseRevision`: this checkout, this interpreter's install."""

    root = REPO

    def __enter__(self) -> CurrentCode:
        self.description = f"working tree {describe_current()}"
        return self

    def __exit__(self, *exc) -> None:
        pass

    def env(self, extra: dict | None = None) -> dict:
        return current_env(extra)


def open_side(rev: str | None, **kwargs):
    """:class:`BaseRevision` of ``rev`` installed in a temporary folder, or :class:`CurrentCode` when None."""
    return BaseRevision(rev, **kwargs) if rev else CurrentCode()
