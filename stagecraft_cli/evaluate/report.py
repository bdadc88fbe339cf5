"""The eval report as a rich table and a PNG chart (drawn with OpenCV: no plotting library)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

PAPER = {  # the paper's simulation numbers (env Three), for the table's last column
    ("weak", "none"): "0%", ("weak", "stagecraft"): "66% (3.09 removals)",
    ("strong", "none"): "85%", ("strong", "stagecraft"): "98% (1.14 removals)",
}


def table(report: dict):
    from rich.table import Table

    t = Table(title="stagecraft eval: success in the evaluation scenes", title_justify="left")
    for col in ("policy", "condition", "success [95% CI]", "removals (CoV)", "task objs removed",
                "failed picks", "s / intervention", "minimal+sufficient", "paper"):
        t.add_column(col, justify="left" if col in ("policy", "condition") else "right")
    for st in report["studies"]:
        for name, c in st["conditions"].items():
            lo, hi = c["ci95"]
            ms = c.get("oracle_minimal_and_sufficient")
            t.add_row(st["policy"], name, f"{c['success_rate']:.0%} [{lo:.0%}, {hi:.0%}]",
                      f"{c['mean_removals']:.2f} ({c['removals_cov']:.0%})",
                      str(c["task_relevant_removed"]), str(c["failed_removals"]),
                      f"{c['mean_intervention_s']:.1f}",
                      "-" if ms is None or name == "none" else f"{ms:.0%}",
                      PAPER.get((st["policy"], name), ""))
    return t


def chart(report: dict, path: Path, width: int = 960, height: int = 480) -> Path:
    """Bars: success rate per (policy, condition) with its Wilson interval; dots: mean
    removals (right axis, 0..3)."""
    import cv2

    img = np.full((height, width, 3), 255, np.uint8)
    left, right, top, bottom = 70, 70, 50, 110
    W, H = width - left - right, height - top - bottom
    bars = [(st["policy"], n, c) for st in report["studies"] for n, c in st["conditions"].items()]
    if not bars:
        cv2.imwrite(str(path), img)
        return path
    font = cv2.FONT_HERSHEY_SIMPLEX
    cv2.putText(img, "success rate (bars, 95% Wilson CI) and mean removals (dots)",
                (left, 30), font, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    for k in range(0, 11, 2):
        y = top + H - int(H * k / 10)
        cv2.line(img, (left, y), (left + W, y), (225, 225, 225), 1)
        cv2.putText(img, f"{k * 10}%", (10, y + 5), font, 0.45, (60, 60, 60), 1, cv2.LINE_AA)
        cv2.putText(img, f"{3 * k / 10:.1f}", (left + W + 8, y + 5), font, 0.45, (160, 60, 0), 1,
                    cv2.LINE_AA)
    palette = [(180, 119, 31), (14, 127, 255), (44, 160, 44), (40, 39, 214), (189, 103, 148),
               (75, 86, 140), (194, 119, 227)]
    names = list(dict.fromkeys(n for _, n, _ in bars))
    slot = W / len(bars)
    for i, (pol, name, c) in enumerate(bars):
        x0 = int(left + i * slot + slot * 0.15)
        x1 = int(left + (i + 1) * slot - slot * 0.15)
        y = top + H - int(H * c["success_rate"])
        col = palette[names.index(name) % len(palette)]
        cv2.rectangle(img, (x0, y), (x1, top + H), col, -1)
        lo, hi = c["ci95"]
        xm = (x0 + x1) // 2
        cv2.line(img, (xm, top + H - int(H * lo)), (xm, top + H - int(H * hi)), (0, 0, 0), 2)
        rem = min(c["mean_removals"] / 3.0, 1.0)
        cv2.circle(img, (xm, top + H - int(H * rem)), 6, (160, 60, 0), -1)
        cv2.putText(img, f"{c['success_rate']:.0%}", (x0, y - 6), font, 0.45, (0, 0, 0), 1,
                    cv2.LINE_AA)
        label = name.replace("stagecraft", "SC")
        cv2.putText(img, label, (x0, top + H + 20), font, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(img, pol, (x0, top + H + 40), font, 0.42, (90, 90, 90), 1, cv2.LINE_AA)
    cv2.rectangle(img, (left, top), (left + W, top + H), (0, 0, 0), 1)
    ok, buf = cv2.imencode(".png", img)
    from stagecraft_cli.util.atomic import write_bytes

    write_bytes(path, buf.tobytes())
    return path
