#!/usr/bin/python3
"""Optional set-up step: fetch ISNet (DIS) from npm and convert it for OpenCV dnn.

The learned segmenter is OPTIONAL.  Nothing in kagemusha requires it, and
neither this script's downloads nor its output are ever committed.

What it does (see docs/segmenter.md):
  1. npm install --prefix <cache>/npm @imgly/background-removal-data@1.4.5
     (the npm package is AGPL-3.0; the ISNet model inside is MIT, see the
     package's ThirdPartyLicenses.json).
  2. Reassemble the fp16 ISNet model ("/models/medium") from the hash-named
     chunks listed in dist/resources.json, checking every chunk size and the
     total size.
  3. Convert it to float32 with the `onnx` package: fp16 initializers and
     Constant tensors -> fp32, Cast nodes between float types bypassed,
     graph input/output declared float, unused side outputs pruned (only
     "output", the fused sigmoid mask, is kept).
  4. Optionally re-target the fixed input size (the exported graph has its
     Resize target sizes baked in for 1024x1024; they are rescaled, so any
     multiple of 32 works).
  5. Load each result with cv2.dnn.readNetFromONNX, run one forward pass,
     check output shape/range.
  6. Write <cache>/models/isnet_person_fp32.onnx (1024x1024) atomically, plus
     isnet_person_fp32_<S>.onnx for each --extra-sizes entry, and
     isnet_person_fp32.json (provenance, licence note, preprocessing, sha256).

cache = $KAGEMUSHA_CACHE or ~/.cache/kagemusha.

Requires: npm, python3-onnx, python3-numpy, python3-opencv (Debian packages).
"""

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

PACKAGE = "@imgly/background-removal-data"
VERSION = "1.4.5"
RESOURCE = "/models/medium"  # fp16 ISNet; "/models/small" is a uint8 quantised one
NATIVE_SIZE = 1024
MODEL_BASENAME = "isnet_person_fp32"

# Preprocessing contract, as implemented by @imgly/background-removal 1.4.5
# (dist/index.mjs: runInference / tensorResizeBilinear / tensorHWCtoBCHW):
# the whole frame is resized (stretched, no aspect preservation) bilinearly to
# SxS, RGB order, x_norm = (x - 128) / 256, NCHW float32; the "output" tensor
# is 1x1xSxS, already passed through a sigmoid (range 0..1).  Measured on our
# videos: a square (aspect-preserving) crop around the person works far better
# than stretching a portrait frame, and S=1024 is the only size that is good.
PREPROCESS = {
    "input_name": "input",
    "input_shape": "1x3xSxS (NCHW, float32)",
    "resize": "bilinear to SxS, aspect ratio NOT kept (imgly stretches the whole "
              "frame); kagemusha: feed a SQUARE crop around the person instead, "
              "it is much better (docs/segmenter.md)",
    "colour_order": "RGB",
    "pixel_range": "0..255 (uint8 values, not pre-divided)",
    "mean": [128.0, 128.0, 128.0],
    "std": [256.0, 256.0, 256.0],
    "formula": "x = (pixel - 128) / 256",
    "opencv": "cv::dnn::blobFromImage(bgr, 1.0/256, cv::Size(S,S), "
              "cv::Scalar(128,128,128), /*swapRB=*/true, /*crop=*/false)",
    "output_name": "output",
    "output_shape": "1x1xSxS float32",
    "output_range": "0..1, sigmoid already applied (do NOT apply again)",
    "postprocess": "resize the SxS map back to the frame size (bilinear); "
                   "threshold e.g. 0.5",
}


def say(msg):
    print("[setup_isnet] " + msg, flush=True)


def fail(msg):
    print("[setup_isnet] ERROR: " + msg, file=sys.stderr, flush=True)
    sys.exit(1)


def cache_dir():
    c = os.environ.get("KAGEMUSHA_CACHE")
    if c:
        return os.path.abspath(os.path.expanduser(c))
    return os.path.join(os.path.expanduser("~"), ".cache", "kagemusha")


def sha256_file(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def npm_install(npm_prefix):
    pkg_dir = os.path.join(npm_prefix, "node_modules", *PACKAGE.split("/"))
    pj = os.path.join(pkg_dir, "package.json")
    if os.path.isfile(pj):
        try:
            with open(pj) as f:
                if json.load(f).get("version") == VERSION:
                    say("%s@%s already installed in %s" % (PACKAGE, VERSION, npm_prefix))
                    return pkg_dir
        except (OSError, ValueError):
            pass
    npm = shutil.which("npm")
    if not npm:
        fail("npm not found; install it (Debian: apt-get install npm) and re-run")
    os.makedirs(npm_prefix, exist_ok=True)
    cmd = [npm, "install", "--prefix", npm_prefix, "--no-audit", "--no-fund",
           "--ignore-scripts", "%s@%s" % (PACKAGE, VERSION)]
    say("running: " + " ".join(cmd) + "  (downloads ~250 MB: ISNet models + onnxruntime-web wasm)")
    r = subprocess.run(cmd)
    if r.returncode != 0:
        fail("npm install failed with exit code %d" % r.returncode)
    if not os.path.isfile(pj):
        fail("npm install finished but %s is missing" % pj)
    return pkg_dir


def reassemble(pkg_dir, out_path):
    dist = os.path.join(pkg_dir, "dist")
    rj = os.path.join(dist, "resources.json")
    try:
        with open(rj) as f:
            resources = json.load(f)
    except (OSError, ValueError) as e:
        fail("cannot read %s: %s" % (rj, e))
    if RESOURCE not in resources:
        fail("%s has no entry %r (entries: %s)" % (rj, RESOURCE, ", ".join(sorted(resources))))
    entry = resources[RESOURCE]
    total = int(entry["size"])
    say("reassembling %s from %d chunks (%d bytes)" % (RESOURCE, len(entry["chunks"]), total))
    pos = 0
    with open(out_path, "wb") as out:
        for c in entry["chunks"]:
            start, end = int(c["offsets"][0]), int(c["offsets"][1])
            if start != pos:
                fail("chunk %s starts at %d, expected %d" % (c["hash"], start, pos))
            path = os.path.join(dist, c["hash"])
            if not os.path.isfile(path):
                fail("chunk file missing: %s" % path)
            with open(path, "rb") as f:
                data = f.read()
            if len(data) != end - start:
                fail("chunk %s has %d bytes, resources.json says %d" % (c["hash"], len(data), end - start))
            out.write(data)
            pos = end
    if pos != total:
        fail("reassembled %d bytes, resources.json says %d" % (pos, total))
    say("reassembled model: %d bytes OK" % total)


def convert_fp32(model):
    """fp16 -> fp32 in place; returns counts for the log."""
    import numpy as np
    from onnx import TensorProto as TP, helper, numpy_helper, AttributeProto

    g = model.graph
    types = {}
    for v in list(g.value_info) + list(g.input) + list(g.output):
        types[v.name] = v.type.tensor_type.elem_type
    for t in g.initializer:
        types[t.name] = t.data_type

    n_init = 0
    for t in g.initializer:
        if t.data_type == TP.FLOAT16:
            t.CopyFrom(numpy_helper.from_array(numpy_helper.to_array(t).astype(np.float32), t.name))
            n_init += 1
    n_const = 0
    for n in g.node:
        for a in n.attribute:
            if a.type == AttributeProto.TENSOR and a.t.data_type == TP.FLOAT16:
                a.t.CopyFrom(numpy_helper.from_array(numpy_helper.to_array(a.t).astype(np.float32), a.t.name))
                n_const += 1
            elif a.type == AttributeProto.TENSORS:
                for t in a.tensors:
                    if t.data_type == TP.FLOAT16:
                        t.CopyFrom(numpy_helper.from_array(numpy_helper.to_array(t).astype(np.float32), t.name))
                        n_const += 1

    # Cast nodes: float<->float16 ones become pass-throughs; a cast *to*
    # float16 from a non-float type is retargeted to float.
    rename, keep, n_bypass, n_retarget = {}, [], 0, 0
    for n in g.node:
        if n.op_type == "Cast":
            to = helper.get_attribute_value(next(a for a in n.attribute if a.name == "to"))
            src = types.get(n.input[0])
            if to in (TP.FLOAT, TP.FLOAT16) and src in (TP.FLOAT, TP.FLOAT16):
                rename[n.output[0]] = n.input[0]
                n_bypass += 1
                continue
            if to == TP.FLOAT16:
                for a in n.attribute:
                    if a.name == "to":
                        a.i = TP.FLOAT
                n_retarget += 1
        keep.append(n)

    def root(x):
        while x in rename:
            x = rename[x]
        return x

    # A bypassed cast that produced a graph output: the producing tensor
    # takes over the output's name instead.
    out_alias = {}
    for o in g.output:
        if o.name in rename:
            r = root(o.name)
            if r in out_alias or any(i.name == r for i in g.input):
                fail("cannot bypass cast feeding graph output %s" % o.name)
            out_alias[r] = o.name
    for n in keep:
        for k, x in enumerate(n.input):
            r = root(x)
            n.input[k] = out_alias.get(r, r)
        for k, x in enumerate(n.output):
            if x in out_alias:
                n.output[k] = out_alias[x]
    del g.node[:]
    g.node.extend(keep)
    for v in list(g.value_info) + list(g.input) + list(g.output):
        if v.type.tensor_type.elem_type == TP.FLOAT16:
            v.type.tensor_type.elem_type = TP.FLOAT
    left = [t.name for t in g.initializer if t.data_type == TP.FLOAT16]
    if left:
        fail("fp16 initializers left after conversion: %s" % left[:5])
    return dict(initializers=n_init, constants=n_const, casts_bypassed=n_bypass,
                casts_retargeted=n_retarget)


def prune(model, keep_output="output"):
    """Keep one graph output and the nodes it needs (drops ISNet side outputs)."""
    g = model.graph
    outs = [o for o in g.output if o.name == keep_output]
    if not outs:
        fail("model has no output named %r (has: %s)" % (keep_output, [o.name for o in g.output]))
    del g.output[:]
    g.output.extend(outs)
    need, live = {keep_output}, []
    for n in reversed(list(g.node)):
        if any(x in need for x in n.output):
            live.append(n)
            need.update(i for i in n.input if i)
    live.reverse()
    dropped = len(g.node) - len(live)
    del g.node[:]
    g.node.extend(live)
    inits = [t for t in g.initializer if t.name in need]
    del g.initializer[:]
    g.initializer.extend(inits)
    vi = [v for v in g.value_info if v.name in need]
    del g.value_info[:]
    g.value_info.extend(vi)
    return dropped


def retarget_size(model, size):
    """Rescale the Resize target sizes baked in for 1024 and set the IO shape."""
    import numpy as np
    from onnx import numpy_helper

    if size % 32:
        fail("input size %d is not a multiple of 32" % size)
    g = model.graph
    producer = {o: n for n in g.node for o in n.output}
    n_fixed = 0
    for n in g.node:
        if n.op_type != "Resize" or len(n.input) < 4 or not n.input[3]:
            continue
        sizes = producer.get(n.input[3])
        if sizes is None or sizes.op_type != "Concat":
            fail("Resize %s: sizes not built by Concat; cannot retarget" % n.name)
        for i in sizes.input:
            k = producer.get(i)
            if k is not None and k.op_type == "Constant":
                t = k.attribute[0].t
                a = numpy_helper.to_array(t)
                if np.any((a * size) % NATIVE_SIZE):
                    fail("Resize %s: target %s not divisible for size %d" % (n.name, a.tolist(), size))
                t.CopyFrom(numpy_helper.from_array((a * size // NATIVE_SIZE).astype(a.dtype), t.name))
                n_fixed += 1
    for v in list(g.input) + list(g.output):
        d = v.type.tensor_type.shape.dim
        d[2].dim_value = size
        d[3].dim_value = size
    del g.value_info[:]
    return n_fixed


def check_opencv(path, size):
    import numpy as np
    try:
        import cv2
    except ImportError:
        fail("python3-opencv (cv2) not importable; install python3-opencv")
    say("checking with OpenCV %s: readNetFromONNX + one forward pass at %dx%d" % (cv2.__version__, size, size))
    try:
        net = cv2.dnn.readNetFromONNX(path)
        img = np.zeros((size, size, 3), np.uint8)
        img[size // 4:3 * size // 4, size // 3:2 * size // 3] = (40, 160, 220)
        blob = cv2.dnn.blobFromImage(img, 1.0 / 256, (size, size), (128, 128, 128), swapRB=True, crop=False)
        net.setInput(blob, "input")
        t = time.time()
        out = net.forward("output")
        dt = time.time() - t
    except cv2.error as e:
        fail("OpenCV could not load/run %s: %s" % (path, e))
    if tuple(out.shape) != (1, 1, size, size):
        fail("unexpected output shape %s" % (out.shape,))
    if not np.all(np.isfinite(out)) or out.min() < -1e-4 or out.max() > 1 + 1e-4:
        fail("output outside 0..1 (min %g max %g)" % (out.min(), out.max()))
    say("OpenCV OK: output %s, range %.3f..%.3f, forward %.2f s" % (out.shape, out.min(), out.max(), dt))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--extra-sizes", default="",
                    help="comma-separated extra fixed input sizes (multiples of 32), e.g. 640,512; "
                         "written as isnet_person_fp32_<S>.onnx. Quality drops a lot below 1024 "
                         "(see docs/segmenter.md).")
    ap.add_argument("--force", action="store_true", help="rebuild even if the model already exists")
    ap.add_argument("--skip-check", action="store_true", help="do not run the OpenCV load/forward check")
    args = ap.parse_args()

    try:
        extra = sorted({int(s) for s in args.extra_sizes.split(",") if s.strip()} - {NATIVE_SIZE})
    except ValueError:
        fail("--extra-sizes must be comma-separated integers")
    for s in extra:
        if s <= 0 or s % 32:
            fail("size %d is not a positive multiple of 32" % s)

    try:
        import onnx
        import numpy  # noqa: F401
    except ImportError as e:
        fail("%s; install python3-onnx and python3-numpy" % e)

    cache = cache_dir()
    models = os.path.join(cache, "models")
    os.makedirs(models, exist_ok=True)
    main_path = os.path.join(models, MODEL_BASENAME + ".onnx")
    json_path = os.path.join(models, MODEL_BASENAME + ".json")
    wanted = [(NATIVE_SIZE, main_path)] + [
        (s, os.path.join(models, "%s_%d.onnx" % (MODEL_BASENAME, s))) for s in extra]
    if not args.force and all(os.path.isfile(p) for _, p in wanted) and os.path.isfile(json_path):
        say("already set up: %s (use --force to rebuild)" % ", ".join(p for _, p in wanted))
        return 0

    say("cache directory: " + cache)
    pkg_dir = npm_install(os.path.join(cache, "npm"))

    tmpdir = tempfile.mkdtemp(prefix=".isnet_", dir=models)
    try:
        src = os.path.join(tmpdir, "isnet_fp16.onnx")
        reassemble(pkg_dir, src)
        source_sha = sha256_file(src)

        say("loading with onnx %s" % onnx.__version__)
        try:
            base = onnx.load(src)
        except Exception as e:  # noqa: BLE001 - any parse error is fatal here
            fail("onnx could not parse the reassembled model: %s" % e)
        inp = [i.name for i in base.graph.input]
        if inp != ["input"]:
            fail("unexpected model inputs %s" % inp)
        stats = convert_fp32(base)
        say("fp16 -> fp32: %(initializers)d initializers, %(constants)d constants, "
            "%(casts_bypassed)d casts bypassed, %(casts_retargeted)d casts retargeted" % stats)
        dropped = prune(base)
        say("pruned %d nodes of unused side outputs; keeping output 'output'" % dropped)
        try:
            onnx.checker.check_model(base)
        except Exception as e:  # noqa: BLE001
            fail("converted model fails onnx.checker: %s" % e)
        serial = base.SerializeToString()

        files = {}
        for size, final in wanted:
            m = onnx.load_from_string(serial)
            if size != NATIVE_SIZE:
                n = retarget_size(m, size)
                say("size %d: rescaled %d Resize targets" % (size, n))
            tmp = os.path.join(tmpdir, os.path.basename(final))
            onnx.save(m, tmp)
            if not args.skip_check:
                check_opencv(tmp, size)
            digest = sha256_file(tmp)
            os.replace(tmp, final)  # same directory -> atomic
            say("wrote %s (%d bytes, sha256 %s)" % (final, os.path.getsize(final), digest))
            files[str(size)] = {"file": os.path.basename(final), "input_size": size,
                                "bytes": os.path.getsize(final), "sha256": digest}

        meta = {
            "model": "ISNet (DIS, Qin et al. 2022), general-use weights as shipped by IMG.LY",
            "source_package": PACKAGE,
            "source_version": VERSION,
            "source_resource": RESOURCE,
            "source_sha256_fp16": source_sha,
            "licence": "Model weights: MIT (ISNET, https://github.com/xuebinqin/DIS, per the "
                       "package's ThirdPartyLicenses.json). The npm package itself is AGPL-3.0: "
                       "this file is produced by the optional, user-run tools/setup_isnet.py and "
                       "must not be committed or redistributed with kagemusha.",
            "conversion": "fp16->fp32 (onnx), Cast nodes bypassed, side outputs pruned; "
                          "other sizes: baked Resize targets rescaled",
            "input_size": NATIVE_SIZE,
            "input_name": PREPROCESS["input_name"],
            "output_name": PREPROCESS["output_name"],
            "colour_order": PREPROCESS["colour_order"],
            "mean": PREPROCESS["mean"],
            "std": PREPROCESS["std"],
            "preprocess": PREPROCESS,
            "sha256": files[str(NATIVE_SIZE)]["sha256"],
            "files": files,
            "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        }
        tmpj = os.path.join(tmpdir, os.path.basename(json_path))
        with open(tmpj, "w") as f:
            json.dump(meta, f, indent=2)
            f.write("\n")
        os.replace(tmpj, json_path)
        say("wrote " + json_path)
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)
    say("done. Model: " + main_path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
