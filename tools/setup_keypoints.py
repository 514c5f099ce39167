#!/usr/bin/python3
"""Set-up step: fetch BlazePose's landmark network from npm and convert it for OpenCV dnn.

The keypoint model is the cue the silhouette lacks (which leg is the left one,
which one is in front; docs/keypoints.md). kagemusha runs without it, but the
initial pose and the tracker use it when it is there. Neither the download nor
the converted model is ever committed.

What it does:
  1. npm install --prefix <cache>/npm @mediapipe/pose@0.5.1675469404 (not again
     when that version is already in the cache: converting again needs no network)
     (Apache-2.0; the package ships the landmark network in three sizes; kagemusha
     converts the largest, pose_landmark_heavy.tflite: on the ground-truth clips its
     3D guesses, fitted onto the body model, are 6-10 % nearer the truth than
     pose_landmark_full's,
     docs/keypoints.md).
  2. Reads the TFLite flatbuffer (a small reader below, with the field indices
     of TensorFlow Lite's schema) and rewrites its graph as ONNX
     (python3-onnx) in NCHW: DEQUANTIZE of the fp16 weights folded into fp32
     initialisers; CONV_2D, DEPTHWISE_CONV_2D (weights transposed, SAME padding
     made explicit the way TensorFlow pads), ADD, PAD, RESIZE_BILINEAR,
     MAX_POOL_2D, RESHAPE (of NHWC data: a transpose first), LOGISTIC; fused
     activations as Relu / Clip. Only the outputs kagemusha reads are kept:
     "landmarks" (1x195), "world_landmarks" (1x117), "presence" (1x1) and
     "segmentation" (1x1x256x256 person logits, which the silhouette stage's
     quality mode checks its outline with); the heat-map head is pruned.
  3. Loads the result with cv2.dnn.readNetFromONNX and checks it: a blank
     input has no person (presence < 0.01).
  4. Writes <cache>/models/blazepose_landmark_heavy.onnx atomically, and
     blazepose_landmark_heavy.json (provenance, licence, sha256).

cache = $KAGEMUSHA_CACHE or ~/.cache/kagemusha.
Requires: npm, python3-onnx, python3-numpy, python3-opencv (Debian packages).
"""
import argparse
import hashlib
import json
import os
import struct
import subprocess
import sys
import tempfile

PACKAGE = "@mediapipe/pose"
VERSION = "0.5.1675469404"
TFLITE = "pose_landmark_heavy.tflite"
MODEL_BASENAME = "blazepose_landmark_heavy"
INPUT_SIZE = 256
OUTPUTS = {"Identity": "landmarks", "Identity_4": "world_landmarks", "Identity_1": "presence",
           "Identity_2": "segmentation"}
# What each output holds (written to the model's JSON; a JSON without "segmentation" is a model
# converted before 2026-12-22, which is rebuilt).
OUTPUT_CONTRACT = {"landmarks": "1x195: 39 x (x, y, z, visibility logit, presence logit), crop pixels",
                   "world_landmarks": "1x117: 39 x (x, y, z) metres about the hips",
                   "presence": "1x1: a person fills the crop, 0..1",
                   "segmentation": "1x1x256x256: person logits over the crop (person where positive)"}

# TensorFlow Lite builtin operator codes and tensor types used here.
DEQUANTIZE, CONV_2D, DEPTHWISE_CONV_2D, ADD, PAD, RESIZE_BILINEAR, MAX_POOL_2D, RESHAPE, LOGISTIC = 6, 3, 4, 0, 34, 23, \
    17, 22, 14
FUSED_NONE, FUSED_RELU, FUSED_RELU6 = 0, 1, 3
PADDING_SAME = 0


def log(msg):
    sys.stderr.write(msg + "\n")
    sys.stderr.flush()


def cache_dir():
    return os.environ.get("KAGEMUSHA_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "kagemusha")


class FlatTable:
    """A flatbuffer table: fields by their index in the schema (vtable slot 4 + 2 i)."""

    def __init__(self, buf, pos):
        self.buf, self.pos = buf, pos
        vtable = pos - struct.unpack_from("<i", buf, pos)[0]
        self.vt_size = struct.unpack_from("<H", buf, vtable)[0]
        self.vtable = vtable

    def _offset(self, i):
        slot = 4 + 2 * i
        return struct.unpack_from("<H", self.buf, self.vtable + slot)[0] if slot < self.vt_size else 0

    def scalar(self, i, fmt, default=0):
        o = self._offset(i)
        return struct.unpack_from("<" + fmt, self.buf, self.pos + o)[0] if o else default

    def _indirect(self, at):
        return at + struct.unpack_from("<I", self.buf, at)[0]

    def _vector(self, i):
        o = self._offset(i)
        if not o:
            return None, 0
        at = self._indirect(self.pos + o)
        return at + 4, struct.unpack_from("<I", self.buf, at)[0]

    def tables(self, i):
        start, n = self._vector(i)
        return [FlatTable(self.buf, self._indirect(start + 4 * k)) for k in range(n)] if start else []

    def array(self, i, dtype):
        import numpy as np
        start, n = self._vector(i)
        return np.frombuffer(self.buf, dtype=dtype, count=n, offset=start) if start else np.zeros(0, dtype)

    def string(self, i):
        start, n = self._vector(i)
        return bytes(self.buf[start:start + n]).decode() if start else None

    def table(self, i):
        o = self._offset(i)
        return FlatTable(self.buf, self._indirect(self.pos + o)) if o else None


def read_tflite(path):
    """Operators and tensors of the model's first subgraph (TensorFlow Lite schema, field indices
    as in its schema.fbs: Model{version, operator_codes, subgraphs, description, buffers},
    SubGraph{tensors, inputs, outputs, operators}, Tensor{shape, type, buffer, name},
    Operator{opcode_index, inputs, outputs, builtin_options_type, builtin_options})."""
    import numpy as np
    buf = open(path, "rb").read()
    model = FlatTable(buf, struct.unpack_from("<I", buf, 0)[0])
    opcodes = [max(oc.scalar(0, "b"), oc.scalar(3, "i")) for oc in model.tables(1)]
    buffers = [b.array(0, np.uint8) for b in model.tables(4)]
    graph = model.tables(2)[0]
    dtypes = {0: np.float32, 1: np.float16, 2: np.int32, 3: np.uint8, 4: np.int64, 9: np.int8}
    tensors = []
    for t in graph.tables(0):
        shape = t.array(0, np.int32).tolist()
        data = buffers[t.scalar(2, "I")] if t.scalar(2, "I") < len(buffers) else None
        value = np.frombuffer(data.tobytes(), dtypes[t.scalar(1, "b")]).reshape(shape) if data is not None and len(data) else None
        tensors.append({"name": t.string(3), "shape": shape, "value": value})
    operators = [{"code": opcodes[op.scalar(0, "I")], "inputs": op.array(1, np.int32).tolist(),
                  "outputs": op.array(2, np.int32).tolist(), "options": op.table(4)} for op in graph.tables(3)]
    return tensors, operators, graph.array(1, np.int32).tolist(), graph.array(2, np.int32).tolist()


def same_padding(in_hw, kernel, stride, dilation):
    """TensorFlow's SAME padding as explicit ONNX pads [top, left, bottom, right] (the odd pixel at the end)."""
    begin, end = [], []
    for size, k, s, d in zip(in_hw, kernel, stride, dilation):
        out = -(-size // s)
        total = max((out - 1) * s + (k - 1) * d + 1 - size, 0)
        begin.append(total // 2)
        end.append(total - total // 2)
    return begin + end


def nchw(shape):
    """A TFLite (NHWC) tensor shape in the converted graph's NCHW order."""
    return [shape[0], shape[3], shape[1], shape[2]] if len(shape) == 4 else list(shape)


def to_onnx(tflite_path):
    import numpy as np
    from onnx import TensorProto, helper, numpy_helper

    tensors, operators, inputs, outputs = read_tflite(tflite_path)
    constant = {i: t["value"] for i, t in enumerate(tensors) if t["value"] is not None}
    nodes, initialisers = [], []
    name = lambda i: "input" if i == inputs[0] else OUTPUTS.get(tensors[i]["name"], "t%d" % i)  # noqa: E731

    def initialiser(value, label):
        initialisers.append(numpy_helper.from_array(np.ascontiguousarray(value), label))
        return label

    def with_activation(out, fused):
        """The node's own output name, and the activation node after it (if any)."""
        if fused == FUSED_NONE:
            return out, None
        pre = out + "_linear"
        if fused == FUSED_RELU:
            return pre, helper.make_node("Relu", [pre], [out])
        if fused == FUSED_RELU6:
            # OpenCV 4.6 reads Clip only in its opset-10 form (min/max attributes).
            return pre, helper.make_node("Clip", [pre], [out], min=0.0, max=6.0)
        raise SystemExit("setup_keypoints: fused activation %d is not supported" % fused)

    for k, op in enumerate(operators):
        code, o, ins, outs = op["code"], op["options"], op["inputs"], op["outputs"]
        if code == DEQUANTIZE:  # fp16 weights: fold into fp32 constants
            constant[outs[0]] = constant[ins[0]].astype(np.float32)
            continue
        x, y = ins[0], outs[0]
        in_shape = tensors[x]["shape"]
        if code in (CONV_2D, DEPTHWISE_CONV_2D):
            padding, stride = o.scalar(0, "b"), (o.scalar(2, "i"), o.scalar(1, "i"))
            if code == CONV_2D:  # Conv2DOptions{padding, stride_w, stride_h, fused, dilation_w, dilation_h}
                fused, dilation = o.scalar(3, "b"), (o.scalar(5, "i", 1), o.scalar(4, "i", 1))
                weights, group = constant[ins[1]].transpose(0, 3, 1, 2), 1  # OHWI -> OIHW
            else:  # DepthwiseConv2DOptions{padding, stride_w, stride_h, multiplier, fused, dilation_w, dilation_h}
                fused, dilation = o.scalar(4, "b"), (o.scalar(6, "i", 1), o.scalar(5, "i", 1))
                weights, group = constant[ins[1]].transpose(3, 0, 1, 2), in_shape[3]  # 1HWO -> O1HW
                if weights.shape[0] != group:
                    raise SystemExit("setup_keypoints: depthwise convolutions with a multiplier are not supported")
            kernel = weights.shape[2:]
            pads = same_padding(in_shape[1:3], kernel, stride, dilation) if padding == PADDING_SAME else [0] * 4
            out, act = with_activation(name(y), fused)
            nodes.append(helper.make_node("Conv", [name(x), initialiser(weights, "w%d" % k), initialiser(constant[ins[2]], "b%d" % k)],
                                          [out], kernel_shape=list(kernel), strides=list(stride),
                                          dilations=list(dilation), pads=pads, group=group))
            if act:
                nodes.append(act)
        elif code == ADD:  # AddOptions{fused}
            args = []
            for i in ins:
                if i in constant:
                    v = constant[i].astype(np.float32)
                    v = v.transpose(0, 3, 1, 2) if v.ndim == 4 else v.reshape(1, -1, 1, 1) if v.ndim == 1 else v
                    args.append(initialiser(v, "a%d_%d" % (k, i)))
                else:
                    args.append(name(i))
            out, act = with_activation(name(y), o.scalar(0, "b") if o else FUSED_NONE)
            nodes.append(helper.make_node("Add", args, [out]))
            if act:
                nodes.append(act)
        elif code == PAD:
            p = constant[ins[1]].astype(np.int64)  # NHWC x (before, after)
            order = [0, 3, 1, 2]
            pads = [int(p[d, 0]) for d in order] + [int(p[d, 1]) for d in order]
            nodes.append(helper.make_node("Pad", [name(x), initialiser(np.array(pads, np.int64), "p%d" % k)], [name(y)],
                                          mode="constant"))
        elif code == RESIZE_BILINEAR:  # ResizeBilinearOptions{-, -, align_corners, half_pixel_centers}
            align, half = o.scalar(2, "?"), o.scalar(3, "?")
            (ih, iw), (oh, ow) = in_shape[1:3], tensors[y]["shape"][1:3]
            mode = "align_corners" if align else "half_pixel" if half else "asymmetric"
            nodes.append(helper.make_node("Resize", [name(x), initialiser(np.zeros(0, np.float32), "r%d" % k),
                                                     initialiser(np.array([1, 1, oh / ih, ow / iw], np.float32), "s%d" % k)],
                                          [name(y)], mode="linear", coordinate_transformation_mode=mode))
        elif code == MAX_POOL_2D:  # Pool2DOptions{padding, stride_w, stride_h, filter_w, filter_h, fused}
            stride, kernel = (o.scalar(2, "i"), o.scalar(1, "i")), (o.scalar(4, "i"), o.scalar(3, "i"))
            if o.scalar(5, "b") != FUSED_NONE:
                raise SystemExit("setup_keypoints: fused activation on pooling is not supported")
            pads = same_padding(in_shape[1:3], kernel, stride, (1, 1)) if o.scalar(0, "b") == PADDING_SAME else [0] * 4
            nodes.append(helper.make_node("MaxPool", [name(x)], [name(y)], kernel_shape=list(kernel),
                                          strides=list(stride), pads=pads))
        elif code == RESHAPE:  # of NHWC data: back to NHWC first, so the element order is TFLite's
            source = name(x)
            if len(in_shape) == 4:
                nodes.append(helper.make_node("Transpose", [source], [source + "_nhwc"], perm=[0, 2, 3, 1]))
                source += "_nhwc"
            shape = initialiser(np.array(tensors[y]["shape"], np.int64), "shape%d" % k)
            nodes.append(helper.make_node("Reshape", [source, shape], [name(y)]))
        elif code == LOGISTIC:
            nodes.append(helper.make_node("Sigmoid", [name(x)], [name(y)]))
        else:
            raise SystemExit("setup_keypoints: TFLite operator %d is not supported by this converter" % code)

    kept_outputs = [i for i in outputs if tensors[i]["name"] in OUTPUTS]
    if len(kept_outputs) != len(OUTPUTS):
        raise SystemExit("setup_keypoints: %s does not have the outputs %s" % (tflite_path, sorted(OUTPUTS)))
    needed, kept = {name(i) for i in kept_outputs}, []
    for node in reversed(nodes):  # prune the heads nobody reads
        if any(out in needed for out in node.output):
            kept.append(node)
            needed.update(node.input)
    kept.reverse()
    used = {i for node in kept for i in node.input}
    graph = helper.make_graph(
        kept, MODEL_BASENAME,
        [helper.make_tensor_value_info("input", TensorProto.FLOAT, [1, 3, INPUT_SIZE, INPUT_SIZE])],
        [helper.make_tensor_value_info(name(i), TensorProto.FLOAT, nchw(tensors[i]["shape"])) for i in kept_outputs],
        [t for t in initialisers if t.name in used])
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 11)], producer_name="kagemusha setup_keypoints")


def check_with_opencv(path):
    import cv2
    import numpy as np
    net = cv2.dnn.readNetFromONNX(path)
    net.setInput(np.zeros((1, 3, INPUT_SIZE, INPUT_SIZE), np.float32))
    landmarks, presence, segmentation = net.forward(["landmarks", "presence", "segmentation"])
    # (The segmentation of a crop without a person means nothing: kagemusha reads it only when
    # the presence says a person is there.)
    if landmarks.size != 195 or segmentation.size != INPUT_SIZE * INPUT_SIZE or float(presence.ravel()[0]) > 0.01:
        raise SystemExit("setup_keypoints: the converted model fails its check (blank input: presence %.3f)"
                         % float(presence.ravel()[0]))


def package_version(prefix):
    """The version of the npm package fetched into `prefix`, or None."""
    try:
        return json.load(open(os.path.join(prefix, "node_modules", *PACKAGE.split("/"), "package.json"))).get("version")
    except (OSError, ValueError):
        return None


def is_current(target):
    """The model is there and was converted with every output kagemusha reads."""
    try:
        info = json.load(open(os.path.splitext(target)[0] + ".json"))
    except (OSError, ValueError):
        return False
    return os.path.isfile(target) and set(OUTPUT_CONTRACT) <= set(info.get("outputs", {}))


def atomic_write(path, data):
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(path), prefix=".tmp-")
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


def main(argv):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--force", action="store_true", help="rebuild even if the model is there")
    parser.add_argument("--tflite", help="convert this pose_landmark_*.tflite instead of fetching it")
    args = parser.parse_args(argv)
    models = os.path.join(cache_dir(), "models")
    target = os.path.join(models, MODEL_BASENAME + ".onnx")
    if is_current(target) and not args.force:
        log("setup_keypoints: %s is there (--force rebuilds it)" % target)
        return 0
    if os.path.isfile(target) and not args.force:
        log("setup_keypoints: %s lacks the person segmentation; converting it again" % target)
    os.makedirs(models, exist_ok=True)
    tflite = args.tflite
    prefix = os.path.join(cache_dir(), "npm")
    cached = os.path.join(prefix, "node_modules", *PACKAGE.split("/"), TFLITE)
    if not tflite and os.path.isfile(cached) and package_version(prefix) == VERSION:
        tflite = cached  # fetched before: converting again needs no network
    if not tflite:
        log("setup_keypoints: npm install %s@%s" % (PACKAGE, VERSION))
        try:
            subprocess.run(["npm", "install", "--no-audit", "--no-fund", "--prefix", prefix, "%s@%s" % (PACKAGE, VERSION)],
                           check=True, stdout=subprocess.DEVNULL)
        except (OSError, subprocess.CalledProcessError) as e:
            raise SystemExit("setup_keypoints: npm could not fetch %s (%s); kagemusha runs without keypoints" % (PACKAGE, e))
        tflite = cached
    if not os.path.isfile(tflite):
        raise SystemExit("setup_keypoints: %s is missing" % tflite)
    model = to_onnx(tflite)
    data = model.SerializeToString()
    fd, tmp = tempfile.mkstemp(dir=models, prefix=".tmp-", suffix=".onnx")
    os.close(fd)
    try:
        open(tmp, "wb").write(data)
        os.chmod(tmp, 0o644)
        check_with_opencv(tmp)
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    info = {"model": os.path.basename(target), "source": "%s@%s/%s" % (PACKAGE, VERSION, os.path.basename(tflite)),
            "licence": "Apache-2.0 (MediaPipe)", "sha256": hashlib.sha256(data).hexdigest(),
            "source_sha256": hashlib.sha256(open(tflite, "rb").read()).hexdigest(),
            "input": "1x3x256x256 RGB in 0..1, a square crop around the person",
            "outputs": OUTPUT_CONTRACT}
    atomic_write(os.path.join(models, MODEL_BASENAME + ".json"), (json.dumps(info, indent=1) + "\n").encode())
    log("setup_keypoints: wrote %s (%.1f MB)" % (target, len(data) / 1e6))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
