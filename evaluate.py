"""Evaluate EfficientPose / ePose: ADD(-S) and the other pose metrics (thin wrapper of ``epose.apps.evaluate_cli``).

    python evaluate.py --weights RUN_OR_H5 linemod [PATH] --object-id 8 [--report report.json]
"""

import sys

from epose.apps.evaluate_cli import main

if __name__ == "__main__":
    sys.exit(main())
