"""Builds kagemusha_native with CMake for the interpreter running pip.

`pip install --no-build-isolation .` runs this with the system's tools only.
Set KAGEMUSHA_CMAKE_BUILD_DIR to reuse an existing CMake build folder (e.g.
build/) instead of compiling everything again.
"""
import os
import shutil
import subprocess
import sys
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

ROOT = Path(__file__).resolve().parent


class CMakeExtension(Extension):
    def __init__(self, name):
        super().__init__(name, sources=[])


class CMakeBuild(build_ext):
    def build_extension(self, ext):
        reuse = os.environ.get("KAGEMUSHA_CMAKE_BUILD_DIR")
        build_dir = Path(reuse or Path(self.build_temp) / "cmake")
        build_dir.mkdir(parents=True, exist_ok=True)
        jobs = str(os.cpu_count() or 2)
        configure = ["cmake", "-S", str(ROOT), "-B", str(build_dir), "-DCMAKE_BUILD_TYPE=Release",
                     f"-DKAGEMUSHA_PYTHON={sys.executable}"]
        if not reuse:
            # A private build folder needs only the module; a reused one keeps
            # its tests (it is usually the developer's build/).
            configure.append("-DKAGEMUSHA_BUILD_TESTS=OFF")
        subprocess.run(configure, check=True)
        subprocess.run(["cmake", "--build", str(build_dir), "--target", "kagemusha_native", "-j", jobs], check=True)
        built = sorted((build_dir / "python").glob("kagemusha_native*.so"))
        if not built:
            raise RuntimeError(f"CMake finished but no kagemusha_native*.so is in {build_dir / 'python'}")
        target = Path(self.get_ext_fullpath(ext.name))
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(built[-1], target)


setup(ext_modules=[CMakeExtension("kagemusha_native")], cmdclass={"build_ext": CMakeBuild})
