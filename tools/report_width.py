"""Measure a report's tables in headless Chromium at a given window width (not run by CI).

    python tools/report_width.py results/quickstart/report.html [--width 1400]
        [--screenshot shot.png] [--chromium PATH]

Loads a copy of the report with a small script added that opens every folded block
(<details>), then measures every table after layout: its width, its right edge, and the width
of the box it sits in (a table wider than its box scrolls sideways and hides columns). The
copy's DOM is read back with --dump-dom. Prints one line per table and exits 1 if any table is
wider than the page or than its box, 0 if none is. Headless Chromium: `apt-get install -y
chromium` on Debian.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

PROBE = """<script>
document.querySelectorAll("details").forEach(function (d) { d.open = true; });
var page = document.documentElement.clientWidth, out = [];
document.querySelectorAll("table").forEach(function (t, i) {
  var r = t.getBoundingClientRect(), box = t.parentElement;
  out.push({name: t.getAttribute("data-name") || t.className || ("table " + i),
            width: Math.round(r.width), right: Math.round(r.right),
            box: box.clientWidth, scroll: t.scrollWidth});
});
var pre = document.createElement("pre");
pre.id = "nwmr-widths";
pre.textContent = JSON.stringify({page: page, body: document.body.scrollWidth, tables: out});
document.body.appendChild(pre);
</script></body>"""

FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--hide-scrollbars",
]


def chromium(path: str | None) -> str:
    for name in [path] if path else ["chromium", "chromium-browser", "google-chrome"]:
        if name and shutil.which(name):
            return shutil.which(name)
    sys.exit("no headless Chromium found (apt-get install -y chromium, or --chromium PATH)")


def measure(report: Path, width: int, exe: str, screenshot: Path | None) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        probe = Path(tmp) / "probe.html"
        text = report.read_text(encoding="utf-8")
        probe.write_text(text.replace("</body>", PROBE, 1), encoding="utf-8")
        flags = [*FLAGS, f"--user-data-dir={tmp}/profile", f"--window-size={width},1200"]
        dom = subprocess.run(
            [exe, *flags, "--dump-dom", probe.as_uri()],
            capture_output=True, text=True, timeout=180,
        ).stdout  # fmt: skip
        if screenshot is not None:  # the page as it loads: folded blocks folded
            shot = Path(tmp) / "report.html"
            shot.write_text(text, encoding="utf-8")
            subprocess.run(
                [exe, *flags, f"--screenshot={screenshot.resolve()}", shot.as_uri()],
                capture_output=True, timeout=180,
            )  # fmt: skip
    found = re.search(r'<pre id="nwmr-widths">(.*?)</pre>', dom, re.S)
    if not found:
        sys.exit(f"{report}: Chromium returned no measurement (is it a report.html?)")
    return json.loads(found.group(1).replace("&quot;", '"').replace("&amp;", "&"))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("report", type=Path)
    p.add_argument("--width", type=int, default=1400, help="window width in px (default 1400)")
    p.add_argument("--screenshot", type=Path, help="also write a screenshot of the page here")
    p.add_argument("--chromium", help="the Chromium executable")
    args = p.parse_args(argv)
    m = measure(args.report, args.width, chromium(args.chromium), args.screenshot)
    page, bad = m["page"], 0
    print(f"{args.report}: window {args.width} px, page {page} px, body {m['body']} px")
    for t in m["tables"]:
        wide = t["right"] > page or t["scroll"] > t["box"] + 1
        bad += wide
        print(f"  {'TOO WIDE' if wide else 'fits    '} {t['name']:<22} {t['width']:>5} px "
              f"(right edge {t['right']}, box {t['box']})")  # fmt: skip
    print(f"{len(m['tables'])} tables, {bad} wider than the page or their box")
    return 1 if bad or m["body"] > page else 0


if __name__ == "__main__":
    sys.exit(main())
