"""``efficientpose.export``: the public name of the export application.

Export and its runtime (``ExportedModel``) live in ``epose.apps.export``, at
the top of the import stack; this module keeps the name that users' code and
``python -m efficientpose.export`` know. It is the one module of the model
package that imports an application, and nothing in the project imports it
(the import-linter contract in ``setup.cfg`` allows exactly this import).
"""

import sys

from epose.apps.export import (  # noqa: F401
    DETECTION_OUTPUTS,
    FORMATS,
    ExportedModel,
    detect_format,
    export_model,
    filter_detections,
    main,
)

if __name__ == "__main__":
    sys.exit(main())
