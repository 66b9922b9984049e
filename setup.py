"""Builds the native sled plugin (a MuJoCo engine plugin in C) as part of `pip install`."""
import os

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext


def _mujoco_paths():
    import mujoco

    root = os.path.dirname(mujoco.__file__)
    lib = [f for f in os.listdir(root) if f.startswith("libmujoco.so")]
    if not lib:
        raise RuntimeError(f"no libmujoco.so in {root}")
    return os.path.join(root, "include"), root, lib[0]


class BuildPlugin(build_ext):
    """Compile the plugin as a plain shared library (it is loaded by MuJoCo, not imported by Python)."""

    def build_extensions(self):
        include, libdir, libname = _mujoco_paths()
        for ext in self.extensions:
            ext.include_dirs.append(include)
            ext.library_dirs.append(libdir)
            # Link by exact file name; at run time `import mujoco` has loaded that same soname.
            ext.libraries.append(":" + libname)
            ext.extra_compile_args += ["-O3", "-std=c11", "-fvisibility=hidden", "-Wall", "-Wno-unused-function"]
        super().build_extensions()

    def get_export_symbols(self, ext):
        return []


setup(
    ext_modules=[Extension("rocketsled_mb._sledplugin", sources=["rocketsled_mb/csrc/sled.c"])],
    cmdclass={"build_ext": BuildPlugin},
)
