"""The eval table: policies side by side, one column each, one row per metric (mean ± std).

The rows are the metrics' own (``env/metrics.py``: ``TABLE_ROWS``, ``OPTIONAL_ROWS``).
"""

from __future__ import annotations

import math

_MISSING = {"mean": math.nan, "std": math.nan}  # a metric an older report does not have: "n/a"


def _shown(mean: float | None) -> bool:
    """Whether an optional row has something to show: a mean that is neither 0 nor missing
    (route completion is NaN where no policy has a route)."""
    return mean is not None and not math.isnan(mean) and mean != 0.0


def _cell(stats: dict[str, float], fmt: str) -> str:
    mean, std = stats["mean"], stats["std"]
    if mean is None or (isinstance(mean, float) and math.isnan(mean)):
        return "n/a"
    if "%" in fmt:
        return fmt.format(mean)
    return f"{fmt.format(mean)} ± {fmt.format(std)}"


def format_table(metrics_by_policy: dict[str, dict[str, dict[str, float]]]) -> str:
    """Policies side by side: one column each, one row per metric (mean ± std)."""
    from drive_rl.env.metrics import OPTIONAL_ROWS, TABLE_ROWS

    labels = list(metrics_by_policy)
    # Optional rows (the shield's, rare outcomes) only where some policy has them (older reports
    # lack the keys).
    rows = [
        (key, title, fmt)
        for key, title, fmt in TABLE_ROWS
        if key not in OPTIONAL_ROWS
        or any(_shown(m.get(key, {}).get("mean")) for m in metrics_by_policy.values())
    ]
    first = max(len(title) for _, title, _ in rows)
    columns = [
        [_cell(metrics_by_policy[label].get(key, _MISSING), fmt) for key, _, fmt in rows]
        for label in labels
    ]
    widths = [
        max(len(label), *(len(c) for c in column))
        for label, column in zip(labels, columns, strict=True)
    ]
    episodes = {int(m["episodes"]["mean"]) for m in metrics_by_policy.values() if "episodes" in m}
    header = (
        "metric".ljust(first)
        + "  "
        + "  ".join(label.rjust(w) for label, w in zip(labels, widths, strict=True))
    )
    lines = [header, "-" * len(header)]
    for row, (_, title, _) in enumerate(rows):
        lines.append(
            title.ljust(first)
            + "  "
            + "  ".join(column[row].rjust(w) for column, w in zip(columns, widths, strict=True))
        )
    if episodes:
        counts = ", ".join(str(e) for e in sorted(episodes))
        lines.append(f"({counts} episode{'' if episodes == {1} else 's'} per policy)")
    return "\n".join(lines)


def _interval_cell(stats: dict, fmt: str) -> str:
    mean, low, high = stats["mean"], stats["low"], stats["high"]
    if mean is None or (isinstance(mean, float) and math.isnan(mean)):
        return "n/a"
    return f"{fmt.format(mean)} [{fmt.format(low)}, {fmt.format(high)}]"


def format_interval_table(intervals_by_setting: dict[str, dict[str, dict]]) -> str:
    """Settings side by side: per metric the mean over seeds and its 95 % bootstrap interval
    (``env/intervals.py``), ``mean [low, high]``."""
    from drive_rl.env.metrics import OPTIONAL_ROWS, TABLE_ROWS

    labels = list(intervals_by_setting)
    rows = [
        (key, title, fmt)
        for key, title, fmt in TABLE_ROWS
        if key not in OPTIONAL_ROWS
        or any(_shown(m.get(key, {}).get("mean")) for m in intervals_by_setting.values())
    ]
    missing = {"mean": math.nan, "low": math.nan, "high": math.nan}
    first = max(len(title) for _, title, _ in rows)
    columns = [
        [_interval_cell(intervals_by_setting[label].get(key, missing), fmt) for key, _, fmt in rows]
        for label in labels
    ]
    widths = [
        max(len(label), *(len(c) for c in column))
        for label, column in zip(labels, columns, strict=True)
    ]
    header = (
        "metric".ljust(first)
        + "  "
        + "  ".join(label.rjust(w) for label, w in zip(labels, widths, strict=True))
    )
    lines = [header, "-" * len(header)]
    for row, (_, title, _) in enumerate(rows):
        lines.append(
            title.ljust(first)
            + "  "
            + "  ".join(column[row].rjust(w) for column, w in zip(columns, widths, strict=True))
        )
    lines.append("(mean over seeds [95 % bootstrap interval, episodes resampled within seeds])")
    return "\n".join(lines)
