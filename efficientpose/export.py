"""``efficientpose.export``: the public name of the export application.

Export (``epose.apps.export``) and its runtime (``epose.apps.runtime``) sit at
the top of the import stack; this module keeps the names that users' code and
``python -m efficientpose.export`` know. It is the one module of the model
package that imports an application, and nothing in the project imports it
(the import-linter contract in ``.importlinter`` allows exactly this import).
"""

import sys

from epose.apps.detection_filter import filter_detections  # noqa: F401
from epose.apps.export import export_model, main  # noqa: F401
from epose.apps.export_format import FORMATS, detect_format  # noqa: F401
from epose.apps.runtime import ExportedModel  # noqa: F401

if __name__ == "__main__":
    sys.exit(main())
