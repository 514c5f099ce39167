"""Find and import the native vision module ``kagemusha_native``.

Plain Python on purpose (no ``bpy``): the same code runs inside Blender, in
pytest and in command-line tools.  Every failure is turned into a
:class:`NativeStatus` with a message a user can act on; nothing here raises,
because an exception escaping into Blender's ``register()`` or a panel's
``draw()`` would hide the add-on instead of explaining what is wrong.

Search order (first hit wins):

1. whatever is already importable on ``sys.path``;
2. the directory in the ``KAGEMUSHA_NATIVE_PATH`` environment variable;
3. the add-on's own ``_native/`` folder (where the packaged zip carries it);
4. the directory set in the add-on preferences;
5. ``<repo>/build/python`` when the add-on runs from a source checkout.
"""

from __future__ import annotations

import importlib
import importlib.machinery
import importlib.util
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional

MODULE_NAME = "kagemusha_native"
ENV_VAR = "KAGEMUSHA_NATIVE_PATH"
PREFERENCES_HINT = "Edit > Preferences > Add-ons > Kagemusha"
BUILD_HINT = "`make build` in the kagemusha checkout"

# Where this package lives: <...>/kagemusha/core/native_loader.py.
# resolve() follows a symlinked add-on folder back into the source checkout.
_PACKAGE_DIR = Path(__file__).resolve().parent.parent

# Matches the interpreter tag of a CPython extension file name, e.g.
# "kagemusha_native.cpython-311-x86_64-linux-gnu.so" -> "311".
_CPYTHON_TAG = re.compile(r"\.cpython-(\d)(\d+)[^.]*\.(so|pyd)$")


@dataclass
class SearchedPlace:
    """One place the loader looked at, and what it found there."""

    source: str  # e.g. "KAGEMUSHA_NATIVE_PATH", "bundled", "preferences"
    path: str
    outcome: str  # human readable, e.g. "directory does not exist"

    def describe(self) -> str:
        return f"{self.source}: {self.path} ({self.outcome})"


@dataclass
class NativeStatus:
    """Result of one loader run; what the UI and the tests look at."""

    ok: bool
    message: str
    version: str = ""
    source: str = ""  # which search step found it
    location: str = ""  # file the module was imported from
    build_info: Dict[str, str] = field(default_factory=dict)
    searched: List[SearchedPlace] = field(default_factory=list)

    @property
    def source_label(self) -> str:
        return SOURCE_LABELS.get(self.source, self.source)

    def diagnostics(self) -> List[str]:
        """Lines for a "Show diagnostics" report or a console dump."""
        lines = [self.message]
        suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
        lines += [f"Python {_python_version()}: needs {MODULE_NAME}{suffix}"]
        lines += [f"searched {place.describe()}" for place in self.searched]
        return lines


class _NotFound(Exception):
    """Internal: a search step found nothing usable (outcome in args[0])."""


class _LoadFailed(Exception):
    """Internal: a candidate file exists but cannot be used (reason in args[0])."""


# How each search step is named in the UI.
SOURCE_LABELS = {
    "sys.path": "Python path",
    ENV_VAR: ENV_VAR,
    "bundled": "bundled in add-on",
    "preferences": "add-on preferences",
    "source checkout": "source checkout",
    "already imported": "already imported",
}

_current: Optional[NativeStatus] = None


def current_status() -> Optional[NativeStatus]:
    """The status of the last loader run, or None if it never ran."""
    return _current


def load_native(preferences_path: str = "", environ=None) -> NativeStatus:
    """Run the search and remember the result; never raises."""
    global _current
    try:
        _current = _search(preferences_path, os.environ if environ is None else environ)
    except Exception as error:  # last resort: the loader itself has a bug
        _current = NativeStatus(
            ok=False,
            message=f"Unexpected error while loading {MODULE_NAME}: {error!r}",
        )
    return _current


def candidate_dirs(preferences_path: str = "", environ=None) -> List[tuple]:
    """The (source, directory) pairs searched after sys.path, in order."""
    environ = os.environ if environ is None else environ
    return [
        (ENV_VAR, _user_path(environ.get(ENV_VAR, ""))),
        ("bundled", str(_PACKAGE_DIR / "_native")),
        ("preferences", _user_path(preferences_path)),
        ("source checkout", _source_checkout_dir()),
    ]


def _user_path(path: str) -> str:
    """Typed by a person: allow ~ and surrounding blanks."""
    path = (path or "").strip()
    return os.path.expanduser(path) if path else ""


def _source_checkout_dir() -> str:
    """<repo>/build/python if this package sits at <repo>/addon/kagemusha."""
    if _PACKAGE_DIR.parent.name != "addon":
        return ""
    return str(_PACKAGE_DIR.parent.parent / "build" / "python")


def _search(preferences_path: str, environ) -> NativeStatus:
    if MODULE_NAME in sys.modules:
        # Extension modules cannot be unloaded: once imported, that copy is
        # what every later import gets, so a retry just reports it again.
        module = sys.modules[MODULE_NAME]
        if _current is not None and _current.ok and _current.location == _origin(module):
            return _current
        source = _current.source if _current is not None and _current.ok else "already imported"
        searched = [SearchedPlace(source, _origin(module), "already imported")]
        return _status_for(module, source, searched)
    searched: List[SearchedPlace] = []
    problems: List[str] = []  # unusable candidates; a later place may still have a good one
    steps = [("sys.path", "")] + candidate_dirs(preferences_path, environ)
    for source, directory in steps:
        if source != "sys.path" and not directory:
            searched.append(SearchedPlace(source, "-", "not set"))
            continue
        try:
            module = _import_from(directory)
        except _NotFound as missing:
            searched.append(SearchedPlace(source, directory or "-", str(missing)))
            continue
        except _LoadFailed as failure:
            searched.append(SearchedPlace(source, directory or "-", "found but unusable"))
            problems.append(str(failure))
            continue
        searched.append(SearchedPlace(source, directory or "-", "found"))
        return _status_for(module, source, searched)
    # A precise reason (wrong Python, missing library) beats "not found".
    message = problems[0] if problems else _not_found_message(searched)
    return NativeStatus(ok=False, message=message, searched=searched)


def _import_from(directory: str):
    """Import the module from `directory`, or from sys.path when it is empty."""
    if not directory:
        spec = importlib.util.find_spec(MODULE_NAME)
        if spec is None:
            raise _NotFound("not importable")
        return _exec_spec(spec)
    if not os.path.isdir(directory):
        raise _NotFound("directory does not exist" if not os.path.exists(directory) else "not a directory")
    spec = importlib.machinery.PathFinder.find_spec(MODULE_NAME, [directory])
    if spec is None:
        _raise_if_wrong_abi(directory)
        raise _NotFound(f"no {MODULE_NAME} module in it")
    return _exec_spec(spec)


def _exec_spec(spec):
    """Import from a spec without adding its directory to sys.path."""
    try:
        module = importlib.util.module_from_spec(spec)
        sys.modules[MODULE_NAME] = module
        spec.loader.exec_module(module)
    except Exception as error:  # ImportError for missing libs, or anything
        sys.modules.pop(MODULE_NAME, None)
        raise _LoadFailed(
            f"{MODULE_NAME} was found at {spec.origin} but could not be loaded: {error}. "
            f"A shared library it needs may be missing (try `ldd {spec.origin}`); "
            f"rebuild it with {BUILD_HINT}."
        ) from error
    return module


def _raise_if_wrong_abi(directory: str) -> None:
    """A file built for another Python deserves its own, precise message."""
    for name in sorted(os.listdir(directory)):
        if not name.startswith(MODULE_NAME + ".") or not name.endswith((".so", ".pyd")):
            continue
        match = _CPYTHON_TAG.search(name)
        built_for = f"{match.group(1)}.{match.group(2)}" if match else "another Python"
        raise _LoadFailed(
            f"Found {name} in {directory}, but it was built for Python {built_for} and "
            f"this Blender runs Python {_python_version()} (needs a file ending in "
            f"{importlib.machinery.EXTENSION_SUFFIXES[0]}). Rebuild the native module "
            f"against Python {sys.version_info.major}.{sys.version_info.minor}."
        )


def _status_for(module, source: str, searched: List[SearchedPlace]) -> NativeStatus:
    version = getattr(module, "__version__", None)
    if not isinstance(version, str):
        return NativeStatus(
            ok=False,
            message=f"{MODULE_NAME} at {_origin(module)} has no __version__; it is not a kagemusha build.",
            source=source,
            searched=searched,
        )
    return NativeStatus(
        ok=True,
        message=f"{MODULE_NAME} {version} loaded ({source}).",
        version=version,
        source=source,
        location=_origin(module),
        build_info=_build_info(module),
        searched=searched,
    )


def _build_info(module) -> Dict[str, str]:
    """build_info() as str -> str; a failure here must not hide the version."""
    try:
        info = module.build_info()
        return {str(key): str(value) for key, value in dict(info).items()}
    except Exception as error:
        return {"error": f"build_info() failed: {error!r}"}


def _not_found_message(searched: List[SearchedPlace]) -> str:
    message = (
        f"The native module {MODULE_NAME} was not found. Build it with {BUILD_HINT}, "
        f"or set the path in {PREFERENCES_HINT}."
    )
    env_place = next((p for p in searched if p.source == ENV_VAR and p.path != "-"), None)
    if env_place is not None:
        message += f" Note: {ENV_VAR} is set to {env_place.path} ({env_place.outcome})."
    return message


def _origin(module) -> str:
    return str(getattr(module, "__file__", "") or "built-in")


def _python_version() -> str:
    return ".".join(str(part) for part in sys.version_info[:3])
