"""Overlays: a predicted frame drawn over its image (ROIs filled in their cost colour on a fixed scale, value,
+-sigma and TNUD label beside each, a colour scale), the file name each frame's overlay gets, and the atomic
image write."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tcp.core.io import atomic_path
from tcp.online.costmap import COLORMAP
from tcp.online.results import FramePrediction


def cost_colours(values, cost_range, cmap=COLORMAP) -> np.ndarray:
    """(n, 3) uint8 RGB colours of costs on a fixed scale ``cost_range = (lo, hi)`` (clipped)."""
    import matplotlib

    lo, hi = cost_range
    v = np.clip((np.asarray(values, dtype=np.float64) - lo) / max(hi - lo, 1e-12), 0.0, 1.0)
    return (np.asarray(matplotlib.colormaps[cmap](v))[..., :3] * 255).round().astype(np.uint8)


def draw_overlay(image, frame: FramePrediction, cost_range, unit="g", cmap=COLORMAP) -> np.ndarray:
    """The image with its ROIs filled and outlined in their cost colour, value, +-sigma and TNUD label beside
    each, and a colour scale on the right. Returns a new RGB uint8 image."""
    import cv2

    out = np.ascontiguousarray(image).copy()
    H, W = out.shape[:2]
    s = max(H / 1080.0, 0.4)
    colours = cost_colours(frame.mean, cost_range, cmap)
    fill = out.copy()
    for k in range(2):
        poly = np.round(frame.polygons[k]).astype(np.int32)
        cv2.fillPoly(fill, [poly], tuple(int(c) for c in colours[k]))
    out = cv2.addWeighted(fill, 0.4, out, 0.6, 0)
    font, th = cv2.FONT_HERSHEY_SIMPLEX, max(1, int(round(2 * s)))
    for k in range(2):
        poly = np.round(frame.polygons[k]).astype(np.int32)
        cv2.polylines(out, [poly], True, tuple(int(c) for c in colours[k]), max(2, int(round(4 * s))), cv2.LINE_AA)
        lines = [
            f"{frame.mean[k]:.3f} {unit}",
            f"+-{frame.std[k]:.3f}",
            "non-uniform" if frame.non_uniform[k] else "uniform",
        ]
        fs = 1.0 * s
        widths = [cv2.getTextSize(t, font, fs, th)[0][0] for t in lines]
        y = int(frame.polygons[k][:, 1].mean())
        x = (
            int(frame.polygons[k][:, 0].min()) - max(widths) - int(15 * s)
            if k == 0
            else int(frame.polygons[k][:, 0].max()) + int(15 * s)
        )
        x = int(np.clip(x, 5, max(5, W - max(widths) - 5)))
        for j, t in enumerate(lines):
            yy = y + int((j - 1) * 38 * s)
            cv2.putText(out, t, (x, yy), font, fs, (0, 0, 0), th + 3, cv2.LINE_AA)
            cv2.putText(out, t, (x, yy), font, fs, (255, 255, 255), th, cv2.LINE_AA)
    _draw_scale(out, cost_range, unit, cmap, s)
    return out


def _draw_scale(out, cost_range, unit, cmap, s):
    import cv2

    H, W = out.shape[:2]
    bh, bw = int(H * 0.5), max(8, int(30 * s))
    x0, y0 = W - bw - int(140 * s), int(H * 0.08)
    ramp = cost_colours(np.linspace(cost_range[1], cost_range[0], bh), cost_range, cmap)  # top = high
    out[y0 : y0 + bh, x0 : x0 + bw] = ramp[:, None, :]
    cv2.rectangle(out, (x0, y0), (x0 + bw, y0 + bh), (0, 0, 0), max(1, int(2 * s)))
    font, fs, th = cv2.FONT_HERSHEY_SIMPLEX, 0.7 * s, max(1, int(round(2 * s)))
    for f in (0.0, 0.5, 1.0):
        v = cost_range[1] - f * (cost_range[1] - cost_range[0])
        y = y0 + int(f * (bh - 1))
        cv2.line(out, (x0 + bw, y), (x0 + bw + int(8 * s), y), (0, 0, 0), th)
        for colour, extra in (((0, 0, 0), 3), ((255, 255, 255), 0)):
            cv2.putText(
                out, f"{v:.2f}", (x0 + bw + int(12 * s), y + int(8 * s)), font, fs, colour, th + extra, cv2.LINE_AA
            )
    for colour, extra in (((0, 0, 0), 3), ((255, 255, 255), 0)):
        cv2.putText(
            out, f"cost ({unit})", (x0 - int(20 * s), y0 - int(15 * s)), font, fs, colour, th + extra, cv2.LINE_AA
        )


def write_image_atomic(path, rgb):
    """Write an RGB uint8 image (format by suffix) via a temporary file and a rename."""
    import cv2

    path = Path(path)
    ok, buf = cv2.imencode(path.suffix or ".png", cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR))
    if not ok:
        raise OSError(f"could not encode {path}")
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.tobytes())
    return path


def overlay_file_name(source, frame_id=None) -> str:
    """The overlay's file name of a frame: ``<frame id, 6 digits>.png`` in a run log or bag, else the source's
    whole name plus ``.png`` (``a.jpg`` -> ``a.jpg.png``, ``a.png`` -> ``a.png.png``: two sources of one folder
    never share an overlay)."""
    return f"{int(frame_id):06d}.png" if frame_id is not None else Path(str(source)).name + ".png"


def overlay_name(frame: FramePrediction) -> str:
    """:func:`overlay_file_name` of a predicted frame."""
    return overlay_file_name(frame.source, frame.frame_id)
