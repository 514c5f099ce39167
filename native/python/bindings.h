#pragma once
// One registration function per pipeline stage's bindings.
#include <pybind11/pybind11.h>

void bind_initialise(pybind11::module_& m);
