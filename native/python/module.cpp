// kagemusha_native: the Python face of the C++ core, for the add-on, the CLI
// and pytest. Long jobs release the GIL (Blender's UI stays responsive) and
// report progress through a Python callable that may return False to cancel.
#include <optional>

#include <pybind11/eigen.h>
#include <pybind11/functional.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>
#include <pybind11/stl/filesystem.h>

#include "bindings.h"
#include "conversions.h"
#include "kagemusha/acquire/calibration_io.h"
#include "kagemusha/acquire/camera.h"
#include "kagemusha/acquire/video_source.h"
#include "kagemusha/pipeline/silhouette_job.h"
#include "kagemusha/pipeline/take_update.h"
#include "kagemusha/silhouette/segmenter.h"
#include "kagemusha/take/take_io.h"
#include "kagemusha/util/errors.h"
#include "kagemusha/util/hash.h"
#include "kagemusha/version.h"

namespace py = pybind11;
namespace fs = std::filesystem;
using namespace kagemusha;
using kagemusha::python::json_to_python;
using kagemusha::python::mat_to_array;
using kagemusha::python::python_to_json;

namespace {

py::dict video_info_dict(const VideoInfo& i) {
  py::dict d;
  d["path"] = i.path;
  d["width"] = i.width;
  d["height"] = i.height;
  d["fps"] = i.fps;
  d["frame_count"] = i.frame_count;
  d["rotation_degrees"] = i.rotation_degrees;
  d["codec"] = i.codec;
  d["duration_seconds"] = i.duration_seconds();
  return d;
}

void bind_errors(py::module_& m) {
  static py::exception<Error> base(m, "Error", PyExc_RuntimeError);
  static py::exception<FileError> file_error(m, "FileError", base.ptr());
  static py::exception<VideoError> video_error(m, "VideoError", base.ptr());
  static py::exception<FormatError> format_error(m, "FormatError", base.ptr());
  static py::exception<InputError> input_error(m, "InputError", base.ptr());
  static py::exception<Cancelled> cancelled(m, "Cancelled", base.ptr());
  // Most specific first: pybind11 tries translators in reverse registration order.
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const FileError& e) {
      file_error(e.what());
    } catch (const VideoError& e) {
      video_error(e.what());
    } catch (const FormatError& e) {
      format_error(e.what());
    } catch (const InputError& e) {
      input_error(e.what());
    } catch (const Cancelled& e) {
      cancelled(e.what());
    } catch (const Error& e) {
      base(e.what());
    } catch (const cv::Exception& e) {
      base((std::string("OpenCV: ") + e.what()).c_str());
    }
  });
}

// Decoding takes milliseconds; let other Python threads (Blender's UI) run meanwhile.
bool read_without_gil(VideoSource& video, cv::Mat& frame) {
  py::gil_scoped_release release;
  return video.read(frame);
}

void bind_video(py::module_& m) {
  py::class_<VideoSource>(m, "VideoReader", "Streaming video decoder (one frame in memory at a time).")
      .def(py::init<const fs::path&>(), py::arg("path"))
      .def_property_readonly("info", [](const VideoSource& v) { return video_info_dict(v.info()); })
      .def("seek", &VideoSource::seek, py::arg("frame"))
      .def_property_readonly("position", &VideoSource::position)
      .def(
          "read",
          [](VideoSource& v) -> py::object {
            cv::Mat frame;
            if (!read_without_gil(v, frame)) return py::none();
            return mat_to_array(frame);
          },
          "Next frame as an HxWx3 BGR uint8 array, or None at the end.")
      .def("__iter__", [](py::object self) { return self; })
      .def("__next__", [](VideoSource& v) {
        cv::Mat frame;
        if (!read_without_gil(v, frame)) throw py::stop_iteration();
        return mat_to_array(frame);
      });
}

void bind_camera(py::module_& m) {
  py::class_<CameraModel>(m, "Camera", "Pinhole camera, OpenCV distortion, x_cam = R X + t (metres).")
      .def(py::init<>())
      .def_readwrite("name", &CameraModel::name)
      .def_readwrite("width", &CameraModel::width)
      .def_readwrite("height", &CameraModel::height)
      .def_readwrite("K", &CameraModel::K)
      .def_readwrite("dist", &CameraModel::dist)
      .def_readwrite("R", &CameraModel::R)
      .def_readwrite("t", &CameraModel::t)
      .def_readwrite("source", &CameraModel::source)
      .def_static("default_guess", &CameraModel::default_guess, py::arg("width"), py::arg("height"))
      .def("project", &CameraModel::project, py::arg("X_world"))
      .def("centre_world", &CameraModel::centre_world)
      .def("scaled", &CameraModel::scaled, py::arg("factor"))
      .def("validate", &CameraModel::validate)
      .def("__repr__", [](const CameraModel& c) {
        return "<Camera '" + c.name + "' " + std::to_string(c.width) + "x" + std::to_string(c.height) + " (" + c.source + ")>";
      });
  m.def("read_calibration", &read_calibration, py::arg("path"), "All cameras of a calibration JSON file.");
  m.def(
      "load_camera",
      [](const fs::path& path, const std::string& name) { return select_camera(read_calibration(path), name, path.string()); },
      py::arg("path"), py::arg("name"));
  m.def(
      "undistort",
      [](const CameraModel& camera, const py::array_t<uint8_t, py::array::c_style | py::array::forcecast>& image) {
        const cv::Mat in = python::array_to_mat(image);
        cv::Mat out;
        Undistorter(camera).apply(in, out);
        return mat_to_array(out);
      },
      py::arg("camera"), py::arg("image"));
}

SilhouetteJobOptions silhouette_options(const fs::path& video, const fs::path& output, const std::string& frames,
                                        const std::string& clean_plate, const std::string& mattes,
                                        const std::string& calibration, const std::string& camera,
                                        const std::string& mode, int work_long_side, bool refine_boundary,
                                        const std::string& segmenter_model, int key_frames, double min_difference,
                                        bool person_check) {
  SilhouetteJobOptions o;
  o.video = video;
  o.output_take = output;
  o.frames = frames;
  o.clean_plate = clean_plate;
  o.mattes = mattes;
  o.mode = mode;
  o.params.work_long_side = work_long_side;
  o.params.refine_boundary = refine_boundary;
  o.segmenter_model = segmenter_model;
  o.key_frames = key_frames;
  o.person_check = person_check;
  if (min_difference > 0) o.params.foreground.min_difference = static_cast<float>(min_difference);
  if (!calibration.empty()) {
    const auto cameras = read_calibration(calibration);
    if (camera.empty() && cameras.size() > 1)
      throw InputError(calibration + " has " + std::to_string(cameras.size()) + " cameras: say which with camera=NAME");
    o.camera = camera.empty() ? cameras.front() : select_camera(cameras, camera, calibration);
  }
  return o;
}

void bind_silhouettes(py::module_& m) {
  m.def(
      "extract_silhouettes",
      [](const fs::path& video, const fs::path& output, const std::string& frames, const std::string& clean_plate,
         const std::string& mattes, const std::string& calibration, const std::string& camera, const std::string& mode,
         int work_long_side, bool refine_boundary, const std::string& segmenter_model, int key_frames,
         double min_difference, bool person_check, const py::object& progress) {
        const SilhouetteJobOptions o = silhouette_options(video, output, frames, clean_plate, mattes, calibration,
                                                          camera, mode, work_long_side, refine_boundary,
                                                          segmenter_model, key_frames, min_difference, person_check);
        const SilhouetteJobReport report =
            python::run_without_gil(progress, [&](const ProgressCallback& cb) { return run_silhouette_job(o, cb); });
        return json_to_python(report.to_json());
      },
      py::arg("video"), py::arg("output"), py::arg("frames") = "", py::arg("clean_plate") = "",
      py::arg("mattes") = "", py::arg("calibration") = "", py::arg("camera") = "", py::arg("mode") = "auto",
      py::arg("work_long_side") = 480, py::arg("refine_boundary") = true, py::arg("segmenter_model") = "",
      py::arg("key_frames") = 12, py::arg("min_difference") = 0.0, py::arg("person_check") = true,
      py::arg("progress") = nullptr,
      "Masks of the person in every frame, written as a new take folder. Returns a report dict. person_check: "
      "mode quality checks each outline against the keypoint network's person segmentation, where installed.");
  m.def(
      "segment_person",
      [](const py::array_t<uint8_t, py::array::c_style | py::array::forcecast>& image, const std::vector<int>& box,
         const std::string& model) {
        if (box.size() != 4) throw py::value_error("box must be [x, y, width, height]");
        const cv::Mat img = python::array_to_mat(image);
        const auto path = model.empty() ? Segmenter::default_model() : std::optional<fs::path>(model);
        if (!path) throw FileError("no segmenter model: run tools/setup_isnet.py (or pass model=PATH)");
        cv::Mat probability;
        {
          py::gil_scoped_release release;
          // As the quality mode runs it: on a square 1.2 times the box's longer side, at 1024.
          const cv::Rect crop = square_around(cv::Rect(box[0], box[1], box[2], box[3]), img.size(), 1.2);
          probability = Segmenter(*path, 1024).probability(img, crop);
        }
        return python::float_mat_to_array(probability);
      },
      py::arg("image"), py::arg("box"), py::arg("model") = "",
      "The optional segmenter's (ISNet's) person probability for a BGR frame, as the quality mode runs it on a "
      "square 1.2 times box [x, y, w, h]: float32, the frame's size, 0 outside the square.");
  m.def(
      "segmenter_model",
      [] {
        const auto p = Segmenter::default_model();
        return p ? p->string() : std::string();
      },
      "Path of the optional segmenter model found on this machine, or '' if none.");
  m.def("write_contact_sheet", &write_take_contact_sheet, py::arg("take"), py::arg("png"), py::arg("tiles") = 12,
        py::call_guard<py::gil_scoped_release>());
}

void bind_take(py::module_& m) {
  m.def(
      "read_take", [](const fs::path& dir) { return json_to_python(take_to_json(read_take(dir))); }, py::arg("path"),
      "Read and validate a take; returns its manifest as a dict.");
  m.def("validate_take", &validate_take_folder, py::arg("path"), "Problems with a take folder (empty list: valid).");
  m.def(
      "write_derived_take",
      [](const fs::path& source_dir, const fs::path& target_dir, const py::dict& manifest, const std::string& stage,
         const py::dict& settings, double seconds, const py::dict& summary) {
        Take take = take_from_json(python_to_json(manifest), target_dir.string() + "/take.json");
        record_stage(take, stage, python_to_json(settings), seconds, python_to_json(summary));
        py::gil_scoped_release release;
        write_derived_take(source_dir, target_dir, take);
      },
      py::arg("source"), py::arg("target"), py::arg("manifest"), py::arg("stage"), py::arg("settings"),
      py::arg("seconds"), py::arg("summary"),
      "Write a take made from SOURCE (an edited, retargeted or simulated motion) atomically as TARGET, with the "
      "stage that made it recorded: the manifest is validated, the source's mesh and textures are carried over "
      "(its masks only where frames use them).");
  m.def(
      "read_mask", [](const fs::path& path) { return mat_to_array(read_mask_png(path)); }, py::arg("path"),
      "A stored mask as an HxW uint8 array of 0/255.");
  m.def("sha256_file", &sha256_file, py::arg("path"), py::call_guard<py::gil_scoped_release>());
}

}  // namespace

PYBIND11_MODULE(kagemusha_native, m) {
  m.doc() = "kagemusha native core: video, cameras, silhouettes, takes, initial pose.";
  m.attr("__version__") = kVersion;
  m.attr("take_format_version") = kTakeFormatVersion;
  m.def("build_info", [] {
    py::dict d;
    d["version"] = kVersion;
    d["opencv"] = KAGEMUSHA_OPENCV_VERSION;
    d["eigen"] = KAGEMUSHA_EIGEN_VERSION;
    d["openexr"] = KAGEMUSHA_OPENEXR_VERSION;
    d["pybind11"] = KAGEMUSHA_PYBIND11_VERSION;
    d["compiler"] = __VERSION__;
    d["take_format_version"] = std::to_string(kTakeFormatVersion);
    return d;
  });
  bind_errors(m);
  bind_video(m);
  bind_camera(m);
  bind_silhouettes(m);
  bind_take(m);
  bind_initialise(m);
  bind_track(m);
  bind_motion(m);
}
