"""Evaluate EfficientPose / ePose: ADD(-S) and the other pose metrics (thin wrapper of ``epose.apps.evaluate_cli``).

    python evaluate.py --weights RUN_OR_H5 linemod [PATH] --object-id 8 [--report report.json]
"""

import sys

from epose.apps.evaluate_cli import main as evaluate_main
from epose.apps.startup import quiet_tensorflow_startup


def main(argv=None) -> int:
    """Parses ``argv`` (default sys.argv[1:]) and evaluates; returns the exit code (0, 2 bad input)."""
    quiet_tensorflow_startup()  # before evaluate_main loads TensorFlow
    return evaluate_main(argv)


if __name__ == "__main__":
    sys.exit(main())
