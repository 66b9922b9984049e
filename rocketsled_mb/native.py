"""Finding and loading the native sled plugin (`rocketsled.sled`, built by `pip install`)."""
import ctypes
import glob
import os

PLUGIN_NAME = "rocketsled.sled"
_handle = None


def library_path() -> str:
    """Path of the compiled plugin library inside the package."""
    here = os.path.dirname(os.path.abspath(__file__))
    found = sorted(glob.glob(os.path.join(here, "_sledplugin*.so")))
    if not found:
        raise RuntimeError(
            f"the native sled plugin is not built (no _sledplugin*.so in {here}); "
            "reinstall the package: pip install -e ."
        )
    return found[0]


def load_plugin() -> None:
    """Register the plugin with MuJoCo once per process (also run by `import mujoco` via entry point)."""
    global _handle
    if _handle is None:
        # ctypes rather than mujoco.mj_loadPluginLibrary: this runs while `import mujoco` is still
        # finishing; the library's constructor registers the plugin.
        _handle = ctypes.CDLL(library_path())
