"""Config dicts as an earlier mjx-grasp wrote them, for the tests of ``config.migrate``."""

from __future__ import annotations

import copy
from typing import Any

from mjx_grasp.config.serialize import FIELD_HISTORY


def written_before(data: dict[str, Any], field: str) -> dict[str, Any]:
    """``data`` as the version before ``field`` wrote it: without that field and every field
    added with or after it (FIELD_HISTORY)."""
    since = next(g for g, fields in enumerate(FIELD_HISTORY) if field in fields)
    out = copy.deepcopy(data)
    for fields in FIELD_HISTORY[since:]:
        for name in fields:
            *parents, leaf = name.split(".")
            d = out
            for part in parents:
                d = d[part]
            d.pop(leaf, None)
    return out
