"""Config keys that were settings once and are not any more.

A flight log's config record may still carry them: reading it drops them. A user's file
that names one is refused by `agent.io.config.load_config`, naming the key and the fix.
"""

from __future__ import annotations

import copy
from collections.abc import Callable

# key path -> why it is no longer a setting
RETIRED: dict[str, str] = {
    f"model.{key}": "now an internal constant of the estimator"
    for key in ("exact_max_cells", "sharp_prior", "sharp_model_error", "sharp_model_error_max",
                "sharp_miss_probability", "sharp_tail_dof", "direction_nodes",
                "meander_nodes", "correlation_s")}


def split_retired(data, is_field: Callable[[str], bool]) -> tuple[object, list[str]]:
    """(`data` without the RETIRED keys it sets that are not fields, those keys' paths).
    `data` is not changed (the sections on a dropped key's path are copied);
    `is_field(path)`: whether the schema still has that key."""
    found: list[str] = []
    if not isinstance(data, dict):
        return data, found
    out = data
    for path in RETIRED:
        *sections, key = path.split(".")
        node = out
        for section in sections:
            node = node.get(section) if isinstance(node, dict) else None
        if not isinstance(node, dict) or key not in node or is_field(path):
            continue
        found.append(path)
        out = parent = copy.copy(out)
        for section in sections:
            parent[section] = copy.copy(parent[section])
            parent = parent[section]
        del parent[key]
    return out, found
