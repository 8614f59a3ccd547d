"""The written forms of an evaluation result: a text table and a JSON report."""

from __future__ import annotations

import json
import math
from typing import Mapping

import numpy as np

from epose.core.files import write_atomically
from eval.matching import FALSE_POSITIVE_KEYS, FALSE_POSITIVE_KINDS

# Columns of the summary table; the error statistics follow on a line of their own.
TABLE_KEYS = ("ADD", "ADD-S", "ADD(-S)", "5cm_5deg", "2D_projection", "mAP", "AUC_ADD-S", "AUC_ADD(-S)")


def format_summary(result: dict) -> str:
    """A text table: one row per class and the overall row."""
    header = f"{'class':<16}{'n':>6}" + "".join(f"{key:>14}" for key in TABLE_KEYS)
    rows = [header]
    for entry in list(result["per_class"].values()) + [{"name": "overall", **result["overall"]}]:
        cells = "".join(
            f"{entry.get(key, math.nan):>14.4f}" if isinstance(entry.get(key), (int, float)) else f"{'-':>14}"
            for key in TABLE_KEYS
        )
        rows.append(f"{str(entry['name'])[:15]:<16}{int(entry.get('num_annotations', 0)):>6}{cells}")
    overall = result["overall"]
    rows.append(
        f"translation error {overall.get('mean_translation_error', math.nan):.3f} +- "
        f"{overall.get('std_translation_error', math.nan):.3f} (data units), rotation error "
        f"{overall.get('mean_rotation_error', math.nan):.3f} +- {overall.get('std_rotation_error', math.nan):.3f} deg"
    )
    if all(key in overall for key in FALSE_POSITIVE_KEYS):
        counts = ", ".join(f"{overall[key]} {kind}" for key, kind in zip(FALSE_POSITIVE_KEYS, FALSE_POSITIVE_KINDS))
        rows.append(f"false positives: {counts} (detections that matched no annotation)")
    unreadable = (result.get("settings") or {}).get("unreadable_images") or {}
    if unreadable:
        rows.append(f"{len(unreadable)} unreadable images skipped (their objects left out): "
                    + "; ".join(unreadable.values()))
    return "\n".join(rows)


def _jsonable(value):
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer, int)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        return None if not math.isfinite(float(value)) else float(value)
    return value


def write_report(result: dict, path) -> None:
    """Writes the evaluation dict as strict JSON (NaN -> null), atomically.

    The text is written to a temporary file beside ``path`` and renamed, so an
    interrupted run never leaves a half-written report in place of a good one.
    """
    write_atomically(path, json.dumps(_jsonable(result), indent=2, allow_nan=False))
