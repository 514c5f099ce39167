"""Line plots for the benchmarks, drawn with OpenCV (no plotting library on the machine).

    line_plot("err.png", {"full": [(0, 41.0), (1, 43.5), ...], "no silhouette": [...]},
              title="walk cam1", xlabel="frame", ylabel="MPJPE (mm)")
"""
import os
import tempfile

import cv2
import numpy as np

COLOURS = [(200, 90, 30), (40, 40, 220), (40, 160, 40), (160, 40, 160), (0, 150, 200), (90, 90, 90),
           (0, 0, 0), (150, 200, 0), (120, 60, 0), (200, 160, 220)]  # BGR; one per series up to ten


def _nice_top(value):
    if value <= 0:
        return 1.0
    magnitude = 10 ** np.floor(np.log10(value))
    for step in (1, 2, 2.5, 5, 10):
        if step * magnitude >= value:
            return float(step * magnitude)
    return float(10 * magnitude)


def line_plot(path, series, title="", xlabel="", ylabel="", size=(900, 380), ymax=None):
    """Write a PNG with one line per entry of `series` (name -> [(x, y), ...]); None y values break a line."""
    width, height = size
    left, right, top, bottom = 70, 170, 34, 44
    image = np.full((height, width, 3), 255, np.uint8)
    points = [(x, y) for s in series.values() for x, y in s if y is not None]
    if not points:
        raise ValueError("nothing to plot")
    x0 = min(p[0] for p in points)
    x1 = max(max(p[0] for p in points), x0 + 1)
    y1 = ymax or _nice_top(max(p[1] for p in points))
    pw, ph = width - left - right, height - top - bottom

    def to_pixel(x, y):
        return (int(left + (x - x0) / (x1 - x0) * pw), int(top + ph - min(y, y1) / y1 * ph))

    font = cv2.FONT_HERSHEY_SIMPLEX
    for k in range(6):  # horizontal grid with labels
        y = y1 * k / 5
        _, py = to_pixel(x0, y)
        cv2.line(image, (left, py), (left + pw, py), (225, 225, 225), 1)
        cv2.putText(image, "%g" % round(y, 3), (8, py + 4), font, 0.4, (60, 60, 60), 1, cv2.LINE_AA)
    for k in range(6):
        x = x0 + (x1 - x0) * k / 5
        px, _ = to_pixel(x, 0)
        cv2.putText(image, "%g" % round(x), (px - 10, top + ph + 16), font, 0.4, (60, 60, 60), 1, cv2.LINE_AA)
    cv2.rectangle(image, (left, top), (left + pw, top + ph), (120, 120, 120), 1)
    for index, (name, data) in enumerate(series.items()):
        colour = COLOURS[index % len(COLOURS)]
        previous = None
        for x, y in data:
            if y is None:
                previous = None
                continue
            p = to_pixel(x, y)
            if previous is not None:
                cv2.line(image, previous, p, colour, 2, cv2.LINE_AA)
            previous = p
        ly = top + 14 + 18 * index
        cv2.line(image, (left + pw + 12, ly - 4), (left + pw + 32, ly - 4), colour, 2)
        cv2.putText(image, name[:18], (left + pw + 38, ly), font, 0.42, (40, 40, 40), 1, cv2.LINE_AA)
    cv2.putText(image, title, (left, 22), font, 0.55, (20, 20, 20), 1, cv2.LINE_AA)
    cv2.putText(image, xlabel, (left + pw // 2 - 20, height - 8), font, 0.45, (40, 40, 40), 1, cv2.LINE_AA)
    cv2.putText(image, ylabel, (left + 4, top + 14), font, 0.42, (40, 40, 40), 1, cv2.LINE_AA)
    write_image(path, image)


def stack(path, paths):
    """Stack PNGs vertically into one (same widths)."""
    images = [cv2.imread(p) for p in paths]
    write_image(path, np.vstack(images))


def write_image(path, image, params=()):
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    handle, temporary = tempfile.mkstemp(suffix=os.path.splitext(path)[1], dir=folder)
    os.close(handle)
    try:
        if not cv2.imwrite(temporary, image, list(params)):
            raise OSError("could not write " + path)
        os.replace(temporary, path)
    finally:
        if os.path.exists(temporary):
            os.unlink(temporary)
