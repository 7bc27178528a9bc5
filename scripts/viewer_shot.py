#!/usr/bin/env python3
"""Opens a page in headless Chromium and screenshots it once it shows a capmesh recording.

    viewer_shot.py URL OUT.png [--kind fleet|matrices] [--timeout S] [--settle S]
                   [--after S] [--fps-seconds S] [--click-matrices X Y]
                   [--chromium NAME] [--size W,H]

Drives Chromium over its DevTools protocol (a minimal WebSocket client, standard library
only) in real time, not virtual time: navigates to URL, then takes a screenshot every second
until one shows the recording (scripts/png_check.py's colours for --kind); then, with
--settle S, takes one every S seconds until two in a row are alike (the data has stopped
arriving; for a saved recording; exit 1 if they never are within --timeout), or with
--after S waits S seconds (a live run keeps changing), and saves the last one to OUT.png.
With --fps-seconds, it then counts the page's animation frames for that long (whether the
page's thread is free). With --click-matrices X Y, it clicks there (the Matrices tab's
name: 150 40 in the default layout at 1600x1000) and times how long until the matrices
show (saved as OUT-matrices.png; exit 1 if they do not within 120 s): how fast the viewer
answers a user. Prints one JSON line: the time until the recording showed, until it
settled, the frames per second, the click's answer, the screenshot. Exit 1 when no
screenshot showed the recording within --timeout seconds (the last one is saved anyway, to
look at), 2 on bad arguments or when Chromium does not start.
"""

import argparse
import base64
import json
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
import urllib.request

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import png_check  # noqa: E402

FLAGS = [
    "--headless",
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
    "--remote-debugging-port=0",
]


class WebSocket:
    """Just enough of RFC 6455 for the DevTools protocol: masked text frames out, frames in."""

    def __init__(self, url):
        assert url.startswith("ws://")
        hostport, _, path = url[5:].partition("/")
        host, _, port = hostport.partition(":")
        self.sock = socket.create_connection((host, int(port)), timeout=60)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            (
                f"GET /{path} HTTP/1.1\r\nHost: {hostport}\r\nUpgrade: websocket\r\n"
                f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                "Sec-WebSocket-Version: 13\r\n\r\n"
            ).encode()
        )
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise ConnectionError("websocket handshake: connection closed")
            head += chunk
        if b" 101 " not in head.split(b"\r\n", 1)[0]:
            raise ConnectionError(f"websocket handshake refused: {head[:200]!r}")
        self.buf = head.split(b"\r\n\r\n", 1)[1]
        self.next_id = 0

    def _read(self, n):
        while len(self.buf) < n:
            chunk = self.sock.recv(1 << 20)
            if not chunk:
                raise ConnectionError("websocket closed")
            self.buf += chunk
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def send_text(self, text):
        data = text.encode()
        header = bytearray([0x81])
        n = len(data)
        if n < 126:
            header.append(0x80 | n)
        elif n < 1 << 16:
            header.append(0x80 | 126)
            header += struct.pack(">H", n)
        else:
            header.append(0x80 | 127)
            header += struct.pack(">Q", n)
        mask = os.urandom(4)
        header += mask
        self.sock.sendall(bytes(header) + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))

    def recv_message(self):
        parts = []
        while True:
            b0, b1 = self._read(2)
            n = b1 & 0x7F
            if n == 126:
                (n,) = struct.unpack(">H", self._read(2))
            elif n == 127:
                (n,) = struct.unpack(">Q", self._read(8))
            mask = self._read(4) if b1 & 0x80 else None
            payload = self._read(n)
            if mask:
                payload = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
            opcode = b0 & 0x0F
            if opcode == 0x8:
                raise ConnectionError("websocket closed by the browser")
            if opcode in (0x9, 0xA):  # ping / pong: ignore
                continue
            parts.append(payload)
            if b0 & 0x80:
                return b"".join(parts).decode()

    def call(self, method, **params):
        self.next_id += 1
        my_id = self.next_id
        self.send_text(json.dumps({"id": my_id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.recv_message())
            if msg.get("id") == my_id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})


def start_chromium(name, size, profile):
    proc = subprocess.Popen(
        [name, *FLAGS, f"--user-data-dir={profile}", f"--window-size={size}", "about:blank"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    port_file = os.path.join(profile, "DevToolsActivePort")
    for _ in range(300):
        if os.path.exists(port_file):
            with open(port_file) as f:
                lines = f.read().split()
            if lines:
                return proc, int(lines[0])
        if proc.poll() is not None:
            break
        time.sleep(0.1)
    proc.kill()
    raise RuntimeError(f"{name} did not start (no DevToolsActivePort in {profile})")


def page_socket(port):
    for _ in range(100):
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as r:
            pages = [t for t in json.load(r) if t.get("type") == "page"]
        if pages:
            return WebSocket(pages[0]["webSocketDebuggerUrl"])
        time.sleep(0.1)
    raise RuntimeError("no page target in Chromium")


class Page:
    """The page's DevTools socket, attached again when Chromium swaps the page's target
    ("Not attached to an active page", seen once right after navigating)."""

    def __init__(self, port):
        self.port = port
        self.ws = page_socket(port)

    def call(self, method, **params):
        for attempt in range(5):
            try:
                return self.ws.call(method, **params)
            except (RuntimeError, ConnectionError, OSError) as e:
                detached = "Not attached" in str(e) or not isinstance(e, RuntimeError)
                if attempt == 4 or not detached:
                    raise
                time.sleep(1)
                self.ws = page_socket(self.port)


FPS_JS = """
new Promise(resolve => {
  let frames = 0; const t0 = performance.now();
  function tick() {
    frames++;
    const dt = performance.now() - t0;
    if (dt < %d) requestAnimationFrame(tick); else resolve(frames / (dt / 1000));
  }
  requestAnimationFrame(tick);
})
"""


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("url")
    ap.add_argument("out")
    ap.add_argument("--kind", choices=["fleet", "matrices"], default="fleet")
    ap.add_argument("--timeout", type=float, default=180)
    ap.add_argument("--settle", type=float, default=0)
    ap.add_argument("--after", type=float, default=0)
    ap.add_argument("--fps-seconds", type=float, default=0)
    ap.add_argument("--click-matrices", nargs=2, type=int, metavar=("X", "Y"), default=None)
    ap.add_argument("--chromium", default=os.environ.get("CHROMIUM", "chromium"))
    ap.add_argument("--size", default="1600,1000")
    args = ap.parse_args()
    width, height = (int(v) for v in args.size.split(","))

    # A timeout's SIGTERM ends the run through `finally`, which stops Chromium.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    profile = tempfile.mkdtemp(prefix="viewer-shot-")
    proc = None
    try:
        try:
            proc, port = start_chromium(args.chromium, args.size, profile)
            ws = Page(port)
        except (RuntimeError, OSError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        ws.call("Emulation.setDeviceMetricsOverride", width=width, height=height,
                deviceScaleFactor=1, mobile=False)
        started = time.monotonic()
        ws.call("Page.navigate", url=args.url)
        shown_after = None
        png = None
        while time.monotonic() - started < args.timeout:
            time.sleep(1)
            png = base64.b64decode(ws.call("Page.captureScreenshot", format="png")["data"])
            with open(args.out, "wb") as f:
                f.write(png)
            if png_check.shows_recording(args.kind, args.out):
                shown_after = time.monotonic() - started
                break
        settled_after = None
        if shown_after is not None and args.after > 0:
            time.sleep(args.after)
            png = base64.b64decode(ws.call("Page.captureScreenshot", format="png")["data"])
            with open(args.out, "wb") as f:
                f.write(png)
        if shown_after is not None and args.settle > 0:
            # Until the data has stopped arriving: two screenshots --settle s apart alike.
            while time.monotonic() - started < args.timeout:
                time.sleep(args.settle)
                again = base64.b64decode(ws.call("Page.captureScreenshot", format="png")["data"])
                with open(args.out, "wb") as f:
                    f.write(again)
                if png_check.same_pixels(png, again):
                    settled_after = time.monotonic() - started
                    break
                png = again
        fps = None
        if shown_after is not None and args.fps_seconds > 0:
            r = ws.call("Runtime.evaluate", expression=FPS_JS % int(args.fps_seconds * 1000),
                        awaitPromise=True, returnByValue=True)
            fps = r.get("result", {}).get("value")
        click_s = None
        if shown_after is not None and args.click_matrices:
            # The second tab's name in the viewer's tab bar (at this window size).
            x, y = args.click_matrices
            t0 = time.monotonic()
            for kind in ("mousePressed", "mouseReleased"):
                ws.call("Input.dispatchMouseEvent", type=kind, x=x, y=y, button="left",
                        clickCount=1)
            tab_png = args.out.replace(".png", "-matrices.png")
            while time.monotonic() - t0 < 120:
                time.sleep(0.25)
                now = base64.b64decode(ws.call("Page.captureScreenshot", format="png")["data"])
                with open(tab_png, "wb") as f:
                    f.write(now)
                if png_check.shows_recording("matrices", tab_png):
                    click_s = time.monotonic() - t0
                    break
        print(json.dumps({
            "url": args.url,
            "screenshot": args.out,
            "kind": args.kind,
            "shows_recording": shown_after is not None,
            "recording_shown_after_s": None if shown_after is None else round(shown_after, 1),
            "settled_after_s": None if settled_after is None else round(settled_after, 1),
            "frames_per_s": None if fps is None else round(fps, 1),
            "matrices_tab_shown_after_click_s": None if click_s is None else round(click_s, 2),
        }))
        if shown_after is None:
            print(f"error: {args.url} showed no recording within {args.timeout:.0f} s "
                  f"(last screenshot: {args.out})", file=sys.stderr)
            return 1
        if args.settle > 0 and settled_after is None:
            print(f"error: {args.url}: the data was still arriving after {args.timeout:.0f} s "
                  f"(last screenshot: {args.out})", file=sys.stderr)
            return 1
        if args.click_matrices and click_s is None:
            print(f"error: {args.url}: no matrices 120 s after the click "
                  f"(last screenshot: {tab_png})", file=sys.stderr)
            return 1
        return 0
    finally:
        if proc is not None:
            proc.terminate()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
        shutil.rmtree(profile, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
