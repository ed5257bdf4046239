"""Build the vehicle FMU (FMI 3.0 or 2.0) from its C sources with FMPy's CMake build support.

The result is a source FMU that also carries a binary for this platform, compiled with all
warnings as errors. Builds are cached by a hash of everything that goes into them, so every
command builds on first use and reuses the FMU while the sources are unchanged.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import zipfile
from pathlib import Path

from vehicle_fmu import codegen

C_DIR = Path(__file__).parent / "c"
PACKAGE_DIR = Path(__file__).parent
# Files whose content decides the build (the generator and variable list included).
_HASHED = ("variables.py", "codegen.py", "build.py")


class FMUBuildError(RuntimeError):
    """The FMU could not be built; the message carries the compiler's output."""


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
        "<html><body><h1>railcosim vehicle FMU</h1><p>" + codegen.DESCRIPTION
        + "</p><p>See docs/vehicle_fmu.md in the railcosim repository.</p></body></html>\n"
    )


def _compile(unzip_dir: Path, build_dir: Path) -> None:
    from fmpy.build import build_platform_binary

    options = {
        "CMAKE_C_FLAGS:STRING": "-Werror",
        "CMAKE_C_STANDARD_LIBRARIES:STRING": "-lm",
    }
    try:
        build_platform_binary(unzip_dir, build_dir=build_dir, all_warnings=True,
                              cmake_options=options)
    except (subprocess.CalledProcessError, FileNotFoundError) as exc:
        raise FMUBuildError(f"building the vehicle FMU failed: {exc}") from exc


def _zip(unzip_dir: Path, fmu_path: Path) -> None:
    fmu_path.parent.mkdir(parents=True, exist_ok=True)
    partial = fmu_path.with_suffix(".fmu.part")
    with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as zf:
        for path in sorted(unzip_dir.rglob("*")):
            if path.is_file():
                zf.write(path, path.relative_to(unzip_dir).as_posix())
    partial.replace(fmu_path)  # atomic: a concurrent reader never sees half an FMU


def build_fmu(fmi_version: int = 3, out: Path | None = None, force: bool = False,
              quiet: bool = True) -> Path:
    """Build (or reuse) the vehicle FMU and return its path."""
    if fmi_version not in (2, 3):
        raise ValueError(f"fmi_version must be 2 or 3, got {fmi_version}")
    cached = default_fmu_path(fmi_version)
    if force or not cached.exists():
        token = codegen.instantiation_token(source_hash(fmi_version))
        with tempfile.TemporaryDirectory(prefix="railcosim-fmu-") as tmp:
            unzip_dir, build_dir = Path(tmp) / "fmu", Path(tmp) / "build"
            build_dir.mkdir()
            _stage(unzip_dir, fmi_version, token)
            if quiet:
                _quiet_compile(unzip_dir, build_dir)
            else:
                _compile(unzip_dir, build_dir)
            _zip(unzip_dir, cached)
    if out is not None and Path(out).resolve() != cached.resolve():
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(cached, out)
        return Path(out)
    return cached


def _quiet_compile(unzip_dir: Path, build_dir: Path) -> None:
    """Compile with CMake's output captured; show it only when the build fails."""
    log = build_dir / "build.log"
    with open(log, "w") as sink:
        saved_out, saved_err = os.dup(1), os.dup(2)
        try:
            os.dup2(sink.fileno(), 1)
            os.dup2(sink.fileno(), 2)
            try:
                _compile(unzip_dir, build_dir)
            finally:
                os.dup2(saved_out, 1)
                os.dup2(saved_err, 2)
        except FMUBuildError as exc:
            raise FMUBuildError(f"{exc}\n{log.read_text()}") from exc
        finally:
            os.close(saved_out)
            os.close(saved_err)
