#pragma once
// One registration function per pipeline stage's bindings.
#include <pybind11/pybind11.h>

void bind_initialise(pybind11::module_& m);
void bind_track(pybind11::module_& m);
void bind_motion(pybind11::module_& m);

#include "kagemusha/model/body_model.h"

namespace kagemusha::python {
// None: the standard adult; a number: the standard adult of that height; a
// dict: a take's body_model.
BodyShape shape_arg(const pybind11::object& shape);
// The 14 CMU joints of a pose as a list of (x, y, z).
pybind11::list joints_list(const BodyShape& shape, const BodyPose& pose);
}  // namespace kagemusha::python
