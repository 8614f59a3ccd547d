"""The built-in default dataset: a synthetic Linemod dataset rendered once into a cache folder.

``default_linemod_path()`` returns ``<cache>/synthetic_linemod_v<FORMAT_VERSION>``, rendering it
first when it is absent or was made with other settings. ``<cache>`` is
``$EFFICIENTPOSE_DATA_DIR`` or, if unset, the user's cache folder plus ``efficientpose``
(``~/.cache/efficientpose`` on Linux, ``~/Library/Caches/efficientpose`` on macOS,
``%LOCALAPPDATA%/efficientpose`` on Windows).
"""

import os
import pathlib
import sys

from generators import synthetic

ENV_VAR = "EFFICIENTPOSE_DATA_DIR"
# 8 objects x 200 images at 640x480 (160 train, 40 test per object, as many training images
# as a real Linemod object has).
DEFAULT_SPEC = synthetic.DatasetSpec(scene="linemod", num_images=200, seed=0)
FOLDER_NAME = f"synthetic_linemod_v{synthetic.FORMAT_VERSION}"


def cache_dir() -> pathlib.Path:
    """The folder holding the built-in datasets: $EFFICIENTPOSE_DATA_DIR or the user cache."""
    override = os.environ.get(ENV_VAR)
    if override:
        return pathlib.Path(override).expanduser()
    if sys.platform == "win32":
        base = pathlib.Path(os.environ.get("LOCALAPPDATA", pathlib.Path.home() / "AppData" / "Local"))
    elif sys.platform == "darwin":
        base = pathlib.Path.home() / "Library" / "Caches"
    else:
        base = pathlib.Path(os.environ.get("XDG_CACHE_HOME") or pathlib.Path.home() / ".cache")
    return base / "efficientpose"


def is_current(path: pathlib.Path, spec: synthetic.DatasetSpec) -> bool:
    """Whether path holds a finished synthetic dataset made with exactly these settings."""
    return synthetic.read_info(path) == spec.describe()


def default_linemod_path(spec: synthetic.DatasetSpec = DEFAULT_SPEC, quiet: bool = False) -> pathlib.Path:
    """The path of the built-in synthetic Linemod dataset, rendered first if needed.

    Args:
        spec: synthetic.DatasetSpec. What to render (the default: DEFAULT_SPEC).
        quiet: bool. Do not print the path or the rendering progress.

    Returns:
        pathlib.Path of a dataset in the Linemod_preprocessed layout (objects 1, 5, 6, 8, 9,
        10, 11, 12; see generators.synthetic.OBJECTS).
    """
    path = cache_dir() / FOLDER_NAME
    if not is_current(path, spec):
        total = spec.num_images * len(spec.objects)
        if not quiet:
            print(f"Rendering the built-in synthetic Linemod dataset ({total} images) into {path} ...", flush=True)
        try:
            synthetic.generate_dataset(path, spec, overwrite=path.exists(),
                                       progress=None if quiet else synthetic.print_progress)
        except (synthetic.SyntheticDataError, OSError):
            if not is_current(path, spec):  # another process may have finished it meanwhile
                raise
    if not quiet:
        print(f"Using the built-in synthetic Linemod dataset at {path}", flush=True)
    return path
