"""Train EfficientPose / ePose (Keras 3).

    python train.py --phi 0 linemod                      # built-in synthetic Linemod, the bunny (object 6)
    python train.py --phi 0 linemod /data/Linemod_preprocessed --object-id 8
    python train.py --phi 0 --scale-subnet --loss-points cube --one-class occlusion /data/Linemod_preprocessed
    python train.py --resume checkpoints/<date>/object_8 # continue an interrupted run

Options: ``python train.py -h``; the logic is ``epose.apps.training``.
"""

import sys

from epose.apps.startup import quiet_tensorflow_startup


def main(argv=None) -> int:
    """Parses ``argv`` (default sys.argv[1:]) and trains; returns the exit code (0, 2 bad input, 3 NaN)."""
    quiet_tensorflow_startup()
    from epose.apps.training import main as train_main

    return train_main(argv)


if __name__ == "__main__":
    sys.exit(main())
