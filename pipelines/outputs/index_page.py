"""The batch index DATASET/out/index.html: one row per sequence with its status, time and reason, linking
its QA report and, when one was written (`--set export_rrd=true`), its Rerun recording (self-contained like
the reports: inline style, no external URL)."""
from __future__ import annotations

import html
from pathlib import Path
from urllib.parse import quote

INDEX_FILE = "index.html"
STATUSES = ("done", "up to date", "failed")
_STYLE = """
body{font-family:system-ui,Helvetica,Arial,sans-serif;margin:24px;color:#222}
table{border-collapse:collapse} td,th{border:1px solid #ccc;padding:4px 10px;text-align:left;font-size:14px}
th{background:#f0f0f0} .num{text-align:right} .done{background:#e3f4e1} .up-to-date{background:#eef2f7}
.failed{background:#fbe3e4;color:#8a0010}
"""


def write_index(out_root, rows) -> Path:
    """Write out_root/index.html atomically for rows, a list of dicts {"sequence": "s01/box_use_01",
    "status": "done" | "up to date" | "failed", "reason": str, "report": path relative to out_root or None,
    "seconds": float, "warnings": int, "recording": the .rrd relative to out_root or None (optional)}; rows keep
    their order; a "recording" column is there when some row's recording is. A report that is not there is not linked; a
    failed row's report is from an earlier run (this run did not reach its report stage), so it is linked as
    such beside the reason, not from the sequence's name. -> the path."""
    from articap.capture.formats.atomic import write_text

    e = html.escape
    counts = {s: sum(r.get("status") == s for r in rows) for s in STATUSES}
    body = []
    recordings = [r.get("recording") if r.get("recording") and (Path(out_root) / r["recording"]).is_file() else None
                  for r in rows]
    for r, rrd in zip(rows, recordings):
        status = str(r.get("status", ""))
        name = e(str(r.get("sequence", "")))
        report = r.get("report")
        if report and not (Path(out_root) / report).is_file():
            report = None
        href = f'href="{e(quote(Path(report).as_posix()))}"' if report else ""
        stale = report and status == "failed"
        link = f"<a {href}>{name}</a>" if report and not stale else name
        reason = e(str(r.get("reason") or ""))
        if stale:
            reason += f' <a class="earlier" {href}>(report of an earlier run)</a>'
        seconds = r.get("seconds")
        sec = "" if seconds is None else f"{float(seconds):.1f}"
        n_warn = int(r.get("warnings") or 0)
        body.append(f'<tr class="{e(status.replace(" ", "-"))}"><td>{link}</td><td>{e(status)}</td>'
                    f'<td class="num">{sec}</td><td class="num">{n_warn}</td><td>{reason}</td>'
                    + (_recording_cell(rrd) if any(recordings) else "") + "</tr>")
    summary = ", ".join(f"{n} {s}" for s, n in counts.items())
    total_warn = sum(int(r.get("warnings") or 0) for r in rows)
    if total_warn:
        summary += f"; {total_warn} warnings (listed in each sequence's report)"
    text = (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>articap batch: {len(rows)} '
            f"sequences</title><style>{_STYLE}</style></head><body>\n<h1>{len(rows)} sequences</h1>\n"
            f'<p id="summary">{e(summary)}</p>\n<table>\n<tr><th>sequence</th><th>status</th><th>seconds</th>'
            f"<th>warnings</th><th>reason</th>{'<th>recording</th>' if any(recordings) else ''}</tr>\n" + "\n".join(body) + "\n</table>\n</body></html>\n")
    path = Path(out_root) / INDEX_FILE
    write_text(path, text)
    return path


def _recording_cell(rrd) -> str:
    """The Rerun recording's link (a browser downloads it; `rerun FILE.rrd` opens it), or an empty cell."""
    if not rrd:
        return "<td></td>"
    e = html.escape
    name = Path(rrd).name
    return (f'<td><a class="rrd" href="{e(quote(Path(rrd).as_posix()))}" title="open with: rerun {e(name)}">'
            f"{e(name)}</a></td>")
