"""Build the vehicle FMU (FMI 3.0 or 2.0) from its C sources with FMPy's CMake build support.

The result is a source FMU that also carries a binary for this platform, compiled with all
warnings as errors. Builds are cached by a hash of everything that goes into them, so every
command builds on first use and reuses the FMU while the sources are unchanged.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path
from typing import TextIO

from vehicle_fmu import codegen
from vehicle_fmu.errors import FMUBuildError

C_DIR = Path(__file__).parent / "c"
PACKAGE_DIR = Path(__file__).parent
# Files whose content decides the build (the generator and variable list included).
_HASHED = ("variables.py", "codegen.py", "build.py")


def cache_dir() -> Path:
    """RAILCOSIM_CACHE if set, else the XDG cache directory (~/.cache/railcosim)."""
    if os.environ.get("RAILCOSIM_CACHE"):
        return Path(os.environ["RAILCOSIM_CACHE"])
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "railcosim"


def source_hash(fmi_version: int) -> str:
    digest = hashlib.sha256(f"fmi{fmi_version}".encode())
    for path in sorted(C_DIR.glob("*.[ch]")):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    for name in _HASHED:
        digest.update((PACKAGE_DIR / name).read_bytes())
    return digest.hexdigest()


def default_fmu_path(fmi_version: int = 3) -> Path:
    h = source_hash(fmi_version)
    return cache_dir() / "fmu" / h[:16] / f"{codegen.MODEL_IDENTIFIER}_fmi{fmi_version}.fmu"


def _stage(unzip_dir: Path, fmi_version: int, token: str) -> None:
    sources = unzip_dir / "sources"
    sources.mkdir(parents=True)
    for name in (*codegen.C_SOURCES, *codegen.C_HEADERS, codegen.FMI_SOURCES[fmi_version]):
        if name.startswith("variables."):
            continue
        shutil.copy2(C_DIR / name, sources / name)
    (sources / "variables.h").write_text(codegen.variables_header(token))
    (sources / "variables.c").write_text(codegen.variables_source())
    if fmi_version == 3:
        (unzip_dir / "modelDescription.xml").write_text(codegen.model_description_fmi3(token))
        (sources / "buildDescription.xml").write_text(codegen.build_description_fmi3())
    else:
        (unzip_dir / "modelDescription.xml").write_text(codegen.model_description_fmi2(token))
    docs = unzip_dir / "documentation"
    docs.mkdir()
    (docs / "index.html").write_text(
        "<html><body><h1>railcosim vehicle FMU</h1><p>"
        + codegen.DESCRIPTION
        + "</p><p>See docs/vehicle_fmu.md in the railcosim repository.</p></body></html>\n"
    )


# -Werror on top of -Wall -Wextra -Wpedantic; only the FMI entry points are exported (FMI's headers
# mark them visibility("default"), everything else of ours stays hidden).
CMAKE_OPTIONS = {
    "CMAKE_C_FLAGS:STRING": "-Werror",
    "CMAKE_C_STANDARD_LIBRARIES:STRING": "-lm",
    "CMAKE_C_VISIBILITY_PRESET:STRING": "hidden",
}
INSTALL_CMAKE = "install CMake (`pip install cmake` or the system's cmake package) and retry"


def find_cmake() -> str:
    """The cmake a user expects: PATH, else the one beside this Python (a venv's bin, where
    `pip install cmake` puts it without the venv being activated), else the cmake package's."""
    found = shutil.which("cmake") or shutil.which("cmake", path=str(Path(sys.executable).parent))
    if found is None:
        try:
            import cmake

            found = shutil.which("cmake", path=cmake.CMAKE_BIN_DIR)
        except (ImportError, AssertionError, AttributeError):  # absent, or a broken install
            found = None
    if found is None:
        raise FMUBuildError(f"building the vehicle FMU needs cmake, found none: {INSTALL_CMAKE}")
    return found


def first_error(log: str, sources: Path) -> str:
    """The line of a build log that names the problem: the first compiler error (its file named
    without the temporary build directory), the first CMake error's message, else the last line."""
    lines = log.splitlines()
    for i, line in enumerate(lines):
        if line.startswith("CMake Error"):
            body = []
            for following in lines[i + 1 :]:
                if following and not following.startswith(" "):
                    break
                body.append(following.strip())
            message = " ".join(" ".join(body).split())
            return message.split(". ")[0].rstrip(".") or line
        if re.search(r"\berror\b( [A-Z]+\d+)?:", line, re.IGNORECASE):
            return line.replace(f"{sources.as_posix()}/", "").strip()
    return next((line.strip() for line in reversed(lines) if line.strip()), "no output")


def _run(command: list[str], log: TextIO, echo: bool) -> int:
    with subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, errors="replace"
    ) as proc:
        assert proc.stdout is not None
        for line in proc.stdout:
            log.write(line)
            if echo:
                sys.stdout.write(line)
    return proc.returncode


def build_with_cmake(
    unzip_dir: Path,
    build_dir: Path,
    log_path: Path,
    cmake_options: dict[str, str],
    *,
    all_warnings: bool,
    echo: bool = False,
) -> bool:
    """Configure and build an extracted FMU's sources into its binaries/ with FMPy's CMake project
    (as fmpy.build.build_platform_binary does, but with the cmake of find_cmake); the output goes
    to log_path, and to stdout if echo. Whether it built; FMUBuildError if cmake cannot be run.
    The one build of FMU sources: the project's FMU (_compile) and a foreign source FMU
    (runtime.VehicleFMU)."""
    import fmpy
    from fmpy.build import create_cmake_settings

    cmake = find_cmake()
    create_cmake_settings(unzip_dir, build_dir, all_warnings=all_warnings, cmake_options=dict(cmake_options))
    project = (Path(fmpy.__file__).parent / "c-code").as_posix()
    steps = (
        ["-S", project, "-B", build_dir.as_posix()],
        ["--build", build_dir.as_posix(), "--target", "install", "--config", "Release"],
    )
    status = 0
    with open(log_path, "w") as log:
        for args in steps:
            try:
                status = _run([cmake, *args], log, echo)
            except OSError as exc:  # found, but not runnable
                raise FMUBuildError(f"cannot run {cmake}: {exc.strerror or exc}; {INSTALL_CMAKE}") from None
            if status != 0:
                break
    return status == 0


def _compile(unzip_dir: Path, build_dir: Path, log_path: Path, echo: bool) -> None:
    """The project's FMU: every warning an error, symbols hidden but FMI's."""
    if not build_with_cmake(unzip_dir, build_dir, log_path, CMAKE_OPTIONS, all_warnings=True, echo=echo):
        error = first_error(log_path.read_text(errors="replace"), unzip_dir / "sources")
        raise FMUBuildError(f"building the vehicle FMU failed: {error} (full log: {log_path})")


def _zip(unzip_dir: Path, fmu_path: Path) -> None:
    fd, partial = tempfile.mkstemp(dir=fmu_path.parent, prefix=fmu_path.name, suffix=".part")
    try:
        with os.fdopen(fd, "wb") as f, zipfile.ZipFile(f, "w", zipfile.ZIP_DEFLATED) as zf:
            for path in sorted(unzip_dir.rglob("*")):
                if path.is_file():
                    zf.write(path, path.relative_to(unzip_dir).as_posix())
        os.replace(partial, fmu_path)  # atomic: a concurrent reader never sees half an FMU
    except BaseException:
        Path(partial).unlink(missing_ok=True)
        raise


def _writable_dir(directory: Path, what: str) -> None:
    """Create directory, or raise one FMUBuildError line naming it and why it cannot be."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):  # a file where a directory should be
        chain = (*reversed(directory.parents), directory)
        file = next((p for p in chain if p.exists() and not p.is_dir()), directory)
        raise FMUBuildError(f"cannot write {what}: {file} is not a directory") from None
    except OSError as exc:
        raise FMUBuildError(f"cannot write {what}: {exc.strerror or exc} ({exc.filename})") from None


def _copy(fmu: Path, out: Path) -> None:
    """Copy the FMU to out, whole or not at all (through a temporary file beside it)."""
    _writable_dir(out.parent, str(out))
    partial: str | None = None
    try:
        fd, partial = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".part")
        with os.fdopen(fd, "wb") as f, open(fmu, "rb") as src:
            shutil.copyfileobj(src, f)
        os.replace(partial, out)
    except OSError as exc:
        if partial is not None:
            Path(partial).unlink(missing_ok=True)
        raise FMUBuildError(f"cannot write {out}: {exc.strerror or exc}") from None


def build_fmu(
    fmi_version: int = 3, out: Path | str | None = None, force: bool = False, quiet: bool = True
) -> Path:
    """Build (or reuse) the vehicle FMU and return its path: out if given (a directory gets the
    FMU's file name), else the cached build. Every failure is an FMUBuildError of one line."""
    if fmi_version not in (2, 3):
        raise ValueError(f"fmi_version must be 2 or 3, got {fmi_version}")
    cached = default_fmu_path(fmi_version)
    if force or not cached.exists():
        _writable_dir(cached.parent, f"the FMU cache {cached.parent} (RAILCOSIM_CACHE moves it)")
        token = codegen.instantiation_token(source_hash(fmi_version))
        with tempfile.TemporaryDirectory(prefix="railcosim-fmu-") as tmp:
            unzip_dir, build_dir = Path(tmp) / "fmu", Path(tmp) / "build"
            build_dir.mkdir()
            _stage(unzip_dir, fmi_version, token)
            # the log stays beside the cached FMU, so a failure's message can point at it
            _compile(unzip_dir, build_dir, cached.with_suffix(".build.log"), echo=not quiet)
            _zip(unzip_dir, cached)
    if out is None:
        return cached
    out = Path(out)
    if out.is_dir():
        out = out / cached.name
    if out.resolve() != cached.resolve():
        _copy(cached, out)
    return out
