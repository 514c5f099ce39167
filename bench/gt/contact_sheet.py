"""Contact sheet: rows = cameras, columns = frames; mask outline and 2D joints drawn."""
import cv2
import numpy as np

# joint pairs drawn as bones (names of bone heads, as in joints3d.json)
SKELETON = [("Hips", "LowerBack"), ("LowerBack", "Spine"), ("Spine", "Spine1"), ("Spine1", "Neck"),
            ("Neck", "Neck1"), ("Neck1", "Head"), ("Head", "HeadTop")]
for _s, _h in (("Left", "L"), ("Right", "R")):
    SKELETON += [("Spine1", _s + "Shoulder"), (_s + "Shoulder", _s + "Arm"), (_s + "Arm", _s + "ForeArm"),
                 (_s + "ForeArm", _s + "Hand"), ("Hips", _s + "UpLeg"), (_s + "UpLeg", _s + "Leg"),
                 (_s + "Leg", _s + "Foot"), (_s + "Foot", _s + "ToeBase")]


def annotate(image, mask, joints_uv, names, scale):
    out = image.copy()
    contours, _ = cv2.findContours((mask > 127).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(out, contours, -1, (0, 255, 0), max(1, int(round(scale))))
    index = {n: i for i, n in enumerate(names)}
    to_px = lambda p: (int(round(p[0] * 16)), int(round(p[1] * 16)))   # sub-pixel drawing
    for a, b in SKELETON:
        if a in index and b in index:
            side = (255, 128, 0) if "Left" in a or "Left" in b else (0, 200, 255)
            cv2.line(out, to_px(joints_uv[index[a]]), to_px(joints_uv[index[b]]), side,
                     max(1, int(round(scale))), cv2.LINE_AA, shift=4)
    for p in joints_uv:
        cv2.circle(out, to_px(p), int(16 * max(1.5, 2 * scale)), (0, 0, 255), -1, cv2.LINE_AA, shift=4)
    return out


def build(frames_by_camera, masks_by_camera, joints2d, names, picks, tile_width=300):
    """frames/masks: {cam: [path per frame]}; joints2d: {cam: (n_frames, n_joints, 2)}."""
    rows = []
    for cam in frames_by_camera:
        tiles = []
        for f in picks:
            image = cv2.imread(frames_by_camera[cam][f])
            mask = cv2.imread(masks_by_camera[cam][f], cv2.IMREAD_GRAYSCALE)
            tile = annotate(image, mask, np.asarray(joints2d[cam][f]), names, image.shape[1] / 640.0)
            height = int(round(tile.shape[0] * tile_width / tile.shape[1]))
            tile = cv2.resize(tile, (tile_width, height), interpolation=cv2.INTER_AREA)
            cv2.putText(tile, "%s f%d" % (cam, f), (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1,
                        cv2.LINE_AA)
            tiles.append(tile)
        rows.append(np.hstack(tiles))
    return np.vstack(rows)
