"""Make the README's pictures: a ``corral report`` figure and a screenshot of the Rerun view of a run.

Usage (from the repository root)::

    .venv/bin/python docs/make_pictures.py [--duration 60] [--out build/pictures] [--python PY]

Runs a short paper run in process (``corral run --viewer none``), ``corral report`` on it, then
opens the run's Rerun recording in the web viewer (``rerun --serve-web``, the recording served over
HTTP, all on 127.0.0.1) and screenshots it in a headless chromium through playwright.  The pictures go to ``docs/img/`` as PNGs
scaled down to stay small (< 300 KB each).

The screenshot tooling is not a project dependency: ``--python`` names an interpreter that has
``playwright`` (e.g. ``python3 -m venv /tmp/shot && /tmp/shot/bin/pip install playwright``), and
the browser is the system's chromium (``apt-get install -y chromium``); playwright's own browser
download is not used.
"""

from __future__ import annotations

import argparse
import shutil
import socket
import subprocess
import sys
import textwrap
import threading
import time
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
IMG = ROOT / "docs" / "img"
#: the report figure shown in the README (corral.report.figures writes it)
REPORT_FIGURE = "fig2_paths.png"
#: longest side of a committed picture, pixels
MAX_SIDE_PX = 1200
MAX_BYTES = 300_000
#: how long the web viewer gets to connect, load the recording and draw it
VIEWER_SETTLE_S = 90.0
#: the recording's timeline (corral.viz.layout)
TIMELINE = "sim"

SHOT = textwrap.dedent(
    """
    import sys, time
    from playwright.sync_api import sync_playwright
    url, out, chromium, settle = sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4])
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium, headless=True,
                                     args=["--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                                           "--ignore-gpu-blocklist", "--no-sandbox"])
        page = browser.new_page(viewport={"width": 1400, "height": 860})
        page.goto(url, timeout=60_000)
        time.sleep(settle)
        # pause, then put the time cursor late in the run: a click near the right end of the time bar
        page.keyboard.press("Space")
        page.mouse.click(1120, 846)
        time.sleep(20)
        page.screenshot(path=out)
        browser.close()
    """
)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_port(port: int, timeout_s: float) -> None:
    """Bounded wait until something listens on 127.0.0.1:port."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.2)
    raise TimeoutError(f"nothing listens on 127.0.0.1:{port} after {timeout_s:g} s")


def _serve_files(root: Path) -> ThreadingHTTPServer:
    """Serve ``root`` on 127.0.0.1 (a free port) from a thread, with the CORS header the web viewer needs."""

    class Handler(SimpleHTTPRequestHandler):
        def __init__(self, *a: object, **kw: object) -> None:
            super().__init__(*a, directory=str(root), **kw)  # type: ignore[arg-type]

        def end_headers(self) -> None:
            self.send_header("Access-Control-Allow-Origin", "*")
            super().end_headers()

        def log_message(self, *a: object) -> None:  # quiet
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server


def _shrink(src: Path, dst: Path) -> None:
    """Copy ``src`` to ``dst`` as a PNG no larger than MAX_SIDE_PX a side, palette-quantised if still big."""
    from PIL import Image

    im = Image.open(src).convert("RGB")
    im.thumbnail((MAX_SIDE_PX, MAX_SIDE_PX), Image.LANCZOS)
    im.save(dst, optimize=True)
    if dst.stat().st_size > MAX_BYTES:
        im.quantize(colors=128, method=Image.MEDIANCUT).save(dst, optimize=True)
    if dst.stat().st_size > MAX_BYTES:
        raise RuntimeError(f"{dst}: {dst.stat().st_size} bytes, more than {MAX_BYTES}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds of the paper run")
    ap.add_argument("--out", default=str(ROOT / "build" / "pictures"), help="the run directory")
    ap.add_argument("--python", default=sys.executable, help="an interpreter with playwright")
    ap.add_argument("--chromium", default=shutil.which("chromium") or "/usr/bin/chromium")
    args = ap.parse_args(argv)
    run_dir = Path(args.out)
    corral = [str(Path(sys.executable).with_name("corral"))]
    subprocess.run(corral + ["run", str(ROOT / "scenarios" / "paper.toml"), "--transport", "inproc",
                             "--duration", str(args.duration), "--viewer", "none", "--quiet", "--uncertified", "--out", str(run_dir)],
                   check=True, timeout=600)
    subprocess.run(corral + ["report", str(run_dir)], check=True, timeout=600)
    IMG.mkdir(parents=True, exist_ok=True)
    _shrink(run_dir / "figures" / REPORT_FIGURE, IMG / "report_paths.png")

    rrd = sorted(run_dir.glob("run*.rrd"))[0]
    web, grpc = _free_port(), _free_port()
    files = _serve_files(run_dir)
    rerun = Path(sys.executable).with_name("rerun")
    viewer = subprocess.Popen([str(rerun), "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", str(web),
                               "--port", str(grpc)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_port(web, 30.0)
        # the web viewer fetches the recording itself, over HTTP from 127.0.0.1
        url = f"http://127.0.0.1:{web}/?url=http://127.0.0.1:{files.server_port}/{rrd.name}"
        raw = run_dir / "rerun_view.png"
        subprocess.run([args.python, "-c", SHOT, url, str(raw), args.chromium, str(VIEWER_SETTLE_S)],
                       check=True, timeout=VIEWER_SETTLE_S + 150)
    finally:
        files.shutdown()
        viewer.terminate()
        try:
            viewer.wait(timeout=10)
        except subprocess.TimeoutExpired:
            viewer.kill()
            viewer.wait(timeout=10)
    _shrink(raw, IMG / "rerun_view.png")
    for name in ("report_paths.png", "rerun_view.png"):
        print(f"docs/img/{name}: {(IMG / name).stat().st_size} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
