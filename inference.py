"""6D object poses from images, a folder, a video or a webcam; see epose/apps/inference.py.

    python inference.py --weights phi0_linemod.h5 --phi 0 --num-classes 1 \\
        --input images/ --camera-file info.yml --output predictions/
"""

import sys

from epose.apps.startup import quiet_tensorflow_startup


def main(argv=None):
    quiet_tensorflow_startup()
    from epose.apps.inference import main as run_main

    return run_main(argv)


if __name__ == "__main__":
    sys.exit(main())
