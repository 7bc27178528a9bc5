#!/usr/bin/env python3
"""Checks that screenshots of the rerun web viewer show a capmesh recording.

    png_check.py fleet IMAGE.png [IMAGE.png ...]   the Fleet tab (floor, graphs, legend)
    png_check.py matrices IMAGE.png                 the Matrices tab (Fig. 14)
    png_check.py differ A.png B.png                 two screenshots that must differ

A page without the recording (the viewer's welcome screen, "loading", a connection that
failed) has none of the colours capmesh draws: LED green/blue/purple, table brown, box
orange (fleet); the row names' strip, tinted by domain (matrices). Each kind
needs enough pixels close to enough of its colours. Exit 1 with what is missing, 0 when all
pass. Standard library only (PNG decoded with zlib).
"""

import struct
import sys
import zlib

# Colours capmesh draws (viz/src/led.rs, viz/src/style.rs), by what they are.
FLEET = {
    "LED green (idle)": (40, 200, 60),
    "LED blue (agent)": (40, 90, 255),
    "LED purple (seeking help)": (170, 60, 200),
    "table brown": (130, 90, 50),
    "box orange": (220, 160, 60),
    "perception yellow (graph)": (250, 200, 40),
}
# The row names' strip: each domain's colour halfway to white (style.rs's `lighten`).
MATRICES = {
    "perception yellow (row strip)": (252, 227, 147),
    "manipulation orange (row strip)": (247, 182, 147),
    "locomotion green (row strip)": (172, 217, 172),
}
# How close a pixel must be (largest channel difference), how many pixels a colour needs,
# and how many of the colours must be there.
TOLERANCE = 28
MIN_PIXELS = 40
NEED = {"fleet": 3, "matrices": 2}


def read_png(path):
    """(width, height, rows of RGB tuples) of an 8-bit RGB or RGBA, non-interlaced PNG."""
    with open(path, "rb") as f:
        data = f.read()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError(f"{path}: not a PNG file")
    pos, idat, header = 8, [], None
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        body = data[pos + 8 : pos + 8 + length]
        pos += 12 + length
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
    if header is None:
        raise ValueError(f"{path}: no IHDR")
    width, height, depth, color, _, _, interlace = header
    if depth != 8 or color not in (2, 6) or interlace != 0:
        raise ValueError(f"{path}: only 8-bit RGB/RGBA non-interlaced PNGs are read")
    bpp = 3 if color == 2 else 4
    raw = zlib.decompress(b"".join(idat))
    stride = width * bpp
    rows, prev = [], bytearray(stride)
    for y in range(height):
        start = y * (stride + 1)
        ftype = raw[start]
        line = bytearray(raw[start + 1 : start + 1 + stride])
        for i in range(stride):
            a = line[i - bpp] if i >= bpp else 0
            b = prev[i]
            c = prev[i - bpp] if i >= bpp else 0
            if ftype == 1:
                line[i] = (line[i] + a) & 0xFF
            elif ftype == 2:
                line[i] = (line[i] + b) & 0xFF
            elif ftype == 3:
                line[i] = (line[i] + (a + b) // 2) & 0xFF
            elif ftype == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                pred = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                line[i] = (line[i] + pred) & 0xFF
        rows.append(bytes(line))
        prev = line
    return width, height, bpp, rows


def colour_counts(path, colours, step=1):
    """Pixels close to each colour (every `step`-th pixel of every `step`-th row, scaled)."""
    width, height, bpp, rows = read_png(path)
    counts = {name: 0 for name in colours}
    targets = list(colours.items())
    for row in rows[::step]:
        for x in range(0, width * bpp, bpp * step):
            r, g, b = row[x], row[x + 1], row[x + 2]
            for name, (tr, tg, tb) in targets:
                if abs(r - tr) <= TOLERANCE and abs(g - tg) <= TOLERANCE and abs(b - tb) <= TOLERANCE:
                    counts[name] += step * step
    return (width, height), counts


def same_pixels(png_a, png_b, margin=40):
    """Whether two screenshots (PNG bytes) show the same, leaving out the top and bottom
    `margin` rows (the viewer's top bar shows a latency that keeps changing)."""
    if png_a == png_b:
        return True
    import tempfile
    rows = []
    for data in (png_a, png_b):
        with tempfile.NamedTemporaryFile(suffix=".png") as f:
            f.write(data)
            f.flush()
            _, h, _, r = read_png(f.name)
        rows.append(r[margin : h - margin])
    return rows[0] == rows[1]


def shows_recording(kind, path, step=3):
    """Whether the screenshot shows the recording (sampled; quiet)."""
    colours = FLEET if kind == "fleet" else MATRICES
    _, counts = colour_counts(path, colours, step)
    return sum(c >= MIN_PIXELS for c in counts.values()) >= NEED[kind]


def check(kind, path):
    colours = FLEET if kind == "fleet" else MATRICES
    size, counts = colour_counts(path, colours)
    present = [n for n, c in counts.items() if c >= MIN_PIXELS]
    summary = ", ".join(f"{n}: {c}" for n, c in counts.items())
    ok = len(present) >= NEED[kind]
    verdict = "shows the recording" if ok else "shows NO recording"
    print(f"{path} ({size[0]}x{size[1]}, {kind}): {verdict}; pixels per colour: {summary}")
    return ok


def main(argv):
    if len(argv) < 3 or argv[1] not in ("fleet", "matrices", "differ"):
        print(__doc__, file=sys.stderr)
        return 2
    if argv[1] == "differ":
        a, b = argv[2:4]
        same = read_png(a)[3] == read_png(b)[3]
        print(f"{a} and {b}: {'identical' if same else 'differ'}")
        return 1 if same else 0
    return 0 if all([check(argv[1], p) for p in argv[2:]]) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv))
