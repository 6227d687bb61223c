"""The QP library a generated folder carries: headers, libraries and licence files, read from the installed
casadi (native target), from the casadi wheel of the same version for another target (downloaded with pip into a
cache), or from a wheel or folder the caller gives (offline work), and checked before anything is written: the
libraries are built for the target, and the headers declare what the route's C source uses.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import os
import posixpath
import re
import struct
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import casadi as ca

from .layout import QP_INCLUDE, QP_LICENSES, ROUTES, TARGET_SPECS, QPRoute, Route, Target, casadi_paths, render

__all__ = ["QPLibrary", "qp_library", "default_cache_dir", "elf_machine", "machine_name", "native_machine"]

logger = logging.getLogger(__name__)

#: ELF machine numbers, for messages.
MACHINES = {3: "x86", 40: "arm", 62: "x86-64", 183: "aarch64"}
_INCLUDE = re.compile(r'^[ \t]*#[ \t]*include[ \t]*[<"]([^>"]+)[>"]', re.MULTILINE)
_LOCAL_INCLUDE = re.compile(r'^[ \t]*#[ \t]*include[ \t]*"([^"]+)"', re.MULTILINE)
_COMMENT = re.compile(r"/\*.*?\*/|//[^\n]*", re.DOTALL)
_DOWNLOAD_TIMEOUT_S = 600.0


@dataclasses.dataclass(frozen=True)
class QPLibrary:
    """The QP library's files for one route and target, read and checked.

    Attributes
    ----------
    files : dict
        Path relative to the generated folder -> content: headers under ``qp/include/``, static libraries under
        ``qp/lib/``, shared libraries at the top, licence files under ``qp/licenses/``.
    origin : str
        Where they came from (no absolute path: it goes into the manifest).
    casadi_version : str
        The version of the casadi they came from ("unknown" for a folder that does not say).
    libraries : dict
        Each library file's folder path -> its sha256.
    """

    files: dict[str, bytes]
    origin: str
    casadi_version: str
    libraries: dict[str, str]

    @property
    def headers_sha256(self) -> str:
        """One digest of every copied header (names and contents): what the solver was compiled against."""
        digest = hashlib.sha256()
        for name in sorted(n for n in self.files if n.startswith(QP_INCLUDE + "/")):
            digest.update(name.encode() + b"\0" + self.files[name] + b"\0")
        return digest.hexdigest()


class _Source:
    """Files of a casadi package folder (``include/``, the libraries), by their path relative to it."""

    def __init__(self, origin: str, version: str) -> None:
        self.origin = origin
        self.version = version

    def read(self, name: str) -> bytes | None:
        raise NotImplementedError

    def close(self) -> None:
        """Release what reading needed."""


class _Folder(_Source):
    def __init__(self, root: Path, origin: str, version: str) -> None:
        super().__init__(origin, version)
        self.root = root

    def read(self, name: str) -> bytes | None:
        path = self.root / name
        return path.read_bytes() if path.is_file() else None


class _Wheel(_Source):
    def __init__(self, path: Path) -> None:
        try:
            self.zip = zipfile.ZipFile(path)
        except (OSError, zipfile.BadZipFile) as exc:
            raise ValueError(f"qp_lib={str(path)!r} is not a readable wheel: {exc}") from None
        self.names = set(self.zip.namelist())
        parts = path.name.split("-")
        super().__init__(f"the wheel {path.name}", parts[1] if len(parts) > 2 else "unknown")

    def read(self, name: str) -> bytes | None:
        member = "casadi/" + name
        return self.zip.read(member) if member in self.names else None

    def close(self) -> None:
        self.zip.close()


def default_cache_dir() -> Path:
    """The user's cache for downloaded wheels: ``$XDG_CACHE_HOME/mecanum_mpc`` (default ``~/.cache/mecanum_mpc``)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "mecanum_mpc"


def _open(qp_lib: str | os.PathLike[str]) -> _Source:
    path = Path(qp_lib)
    if path.is_file() and path.suffix == ".whl":
        return _Wheel(path)
    if path.is_dir():
        root = path / "casadi" if (path / "casadi" / "include").is_dir() else path
        if (root / "include").is_dir():
            infos = sorted(root.parent.glob("casadi-*.dist-info"))
            version = infos[-1].name[len("casadi-"): -len(".dist-info")] if infos else "unknown"
            return _Folder(root, f"the folder {path.name!r}", version)
    raise ValueError(f"qp_lib={str(path)!r} is neither a casadi wheel (.whl) nor a folder with include/ and the QP "
                     "library files (a casadi package folder)")


def _download(version: str, platform: str, cache_dir: str | os.PathLike[str] | None) -> Path:
    """The casadi wheel ``version`` for ``platform``, from the cache or downloaded into it with pip."""
    folder = (Path(cache_dir) if cache_dir is not None else default_cache_dir()) / "wheels"
    found = sorted(folder.glob(f"casadi-{version}-*{platform}*.whl"))
    if found:
        return found[-1]
    python = f"{sys.version_info.major}.{sys.version_info.minor}"
    cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary=:all:", "--platform", platform,
           "--python-version", python, f"casadi=={version}", "--quiet"]
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=folder, prefix=".download-") as tmp:
            logger.info("downloading the casadi %s wheel for %s into %s", version, platform, folder)
            proc = subprocess.run([*cmd, "--dest", tmp], capture_output=True, text=True, check=False,
                                  timeout=_DOWNLOAD_TIMEOUT_S)
            wheels = sorted(Path(tmp).glob("casadi-*.whl"))
            if proc.returncode != 0 or not wheels:
                tail = "\n".join((proc.stdout + proc.stderr).strip().splitlines()[-5:])
                raise ValueError(f"downloading the casadi {version} wheel for {platform} failed (pass the wheel or "
                                 f"an unpacked casadi folder as qp_lib= / --qp-lib to work offline):\n{tail}")
            final = folder / wheels[0].name
            os.replace(wheels[0], final)  # whole or not at all
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise ValueError(f"cannot download the casadi {version} wheel for {platform} into {str(folder)!r}: {exc}"
                         ) from None
    return final


def elf_machine(data: bytes) -> int | None:
    """The ELF machine number of an ELF file or of the first ELF member of an ``ar`` archive; None if neither."""
    if data[:4] == b"\x7fELF" and len(data) >= 20:
        return int(struct.unpack_from("<H" if data[5] == 1 else ">H", data, 18)[0])
    if data[:8] == b"!<arch>\n":
        offset = 8
        while offset + 60 <= len(data):
            size = int(data[offset + 48: offset + 58].decode("ascii", "replace").strip() or 0)
            body = data[offset + 60: offset + 60 + size]
            if body[:4] == b"\x7fELF":
                return elf_machine(body[:64])
            offset += 60 + size + (size & 1)
    return None


def machine_name(machine: int | None) -> str:
    """A readable name of an ELF machine number."""
    return MACHINES.get(machine, f"machine {machine}") if machine is not None else "no ELF machine"


def native_machine() -> int | None:
    """The ELF machine number of the running interpreter (None if it cannot be read)."""
    try:
        with open(os.path.realpath(sys.executable), "rb") as f:
            return elf_machine(f.read(64))
    except OSError:  # pragma: no cover - the interpreter is a file
        return None


def _headers(source: _Source, roots: list[str]) -> dict[str, bytes]:
    """The headers ``roots`` (paths under include/) and everything they include from there, transitively."""
    found: dict[str, bytes] = {}
    todo = [(name, "") for name in roots]
    while todo:
        name, base = todo.pop()
        for candidate in dict.fromkeys((posixpath.normpath(posixpath.join(base, name)), name)):
            if candidate.startswith(("../", "/")) or candidate in found:
                continue
            data = source.read("include/" + candidate)
            if data is not None:
                found[candidate] = data
                text = data.decode("utf-8", "replace")
                todo += [(inc, posixpath.dirname(candidate)) for inc in _INCLUDE.findall(text)]
                break
    return found


def _missing_declarations(route: Route, headers: dict[str, bytes]) -> list[str]:
    text = _COMMENT.sub(" ", "\n".join(h.decode("utf-8", "replace") for h in headers.values()))
    missing = [f"function {f}()" for f in route.functions if not re.search(rf"[\w*]\s*\b{f}\s*\(", text)]
    missing += [f"macro {m}" for m in route.macros if not re.search(rf"#\s*define\s+{m}\b", text)]
    missing += [f"type {t}" for t in route.types if not re.search(rf"(\}}|\btypedef\b[^;]*)\s*\b{t}\s*;", text)]
    return missing


def qp_library(
    qp_solver: QPRoute,
    target: Target,
    qp_lib: str | os.PathLike[str] | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
) -> QPLibrary:
    """Read and check the QP library of route ``qp_solver`` for ``target``.

    From ``qp_lib`` (a casadi wheel or a casadi package folder) when given; else the installed casadi for the
    native target, or the casadi wheel of the installed version for the target's platform, downloaded with pip
    into ``cache_dir`` (default :func:`default_cache_dir`) once.

    Raises
    ------
    ValueError
        A library or header is missing, a library is built for another machine, the headers do not declare what
        the route uses, or the wheel cannot be had.
    """
    route = ROUTES[qp_solver]
    spec = TARGET_SPECS[target]
    version = str(ca.__version__)  # type: ignore[attr-defined]  # casadi's __init__.pyi omits __version__
    source: _Source
    if qp_lib is not None:
        source = _open(qp_lib)
    elif spec.platform is None:
        source = _Folder(casadi_paths()["root"], f"the installed casadi {version}", version)
    else:
        source = _Wheel(_download(version, spec.platform, cache_dir))
    try:
        return _read(route, qp_solver, target, source)
    finally:
        source.close()


def _read(route: Route, qp_solver: QPRoute, target: Target, source: _Source) -> QPLibrary:
    spec = TARGET_SPECS[target]
    files: dict[str, bytes] = {}
    libraries: dict[str, str] = {}
    machine = spec.machine if spec.machine is not None else native_machine()
    for name in route.library_files:
        data = source.read(name)
        if data is None:
            raise ValueError(f"{source.origin} has no {name}, which the {qp_solver.value!r} QP route needs")
        found = elf_machine(data)
        if machine is not None and found != machine:
            raise ValueError(f"{name} of {source.origin} is built for {machine_name(found)}, not for "
                             f"target={target.value!r} ({machine_name(machine)})")
        files[route.folder_path(name)] = data
        libraries[route.folder_path(name)] = hashlib.sha256(data).hexdigest()
    # the library's headers the route's files include (its source, or a private header of its helpers)
    included = (inc for name in (route.source, *route.helpers) for inc in _LOCAL_INCLUDE.findall(render(name)))
    roots = list(dict.fromkeys(inc for inc in included if not inc.startswith("mmpc_")))
    headers = _headers(source, roots)
    absent = [name for name in roots if name not in headers]
    if absent:
        raise ValueError(f"{source.origin} has no {', '.join(absent)} under include/, which the "
                         f"{qp_solver.value!r} QP route needs")
    missing = _missing_declarations(route, headers)
    if missing:
        raise ValueError(f"the {route.name} headers of {source.origin} (casadi {source.version}) do not declare "
                         f"{', '.join(missing)}, which the generated solver uses: use a casadi version that "
                         "mecanum_mpc supports (see its casadi requirement), or pass another qp_lib")
    files.update({f"{QP_INCLUDE}/{name}": data for name, data in headers.items()})
    for name in route.licenses:
        data = source.read(f"include/licenses/{name}")
        if data is not None:
            files[f"{QP_LICENSES}/{name}"] = data
    return QPLibrary(files=files, origin=source.origin, casadi_version=source.version, libraries=libraries)
