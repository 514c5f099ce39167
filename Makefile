# kagemusha — the two commands of the README:
#   make demo   installs what is missing, builds, and runs the main job on the default input
#   make test   installs what is missing, builds, and runs the whole test suite
# Everything runs with Debian's /usr/bin/python3: the interpreter Blender embeds.

PYTHON    ?= /usr/bin/python3
BUILD     ?= build
JOBS      ?= $(shell nproc)
VIDEO     ?=
DEMO_DIR  ?= $(BUILD)/demo
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: all deps build test test-native test-python demo clean addon

all: build

deps:
	@tools/install_deps.sh

# Configure every time (a second or two when nothing changed), so a build
# folder configured differently, e.g. by pip, is put back to the full build.
build: deps
	cmake -S . -B $(BUILD) -DCMAKE_BUILD_TYPE=Release -DKAGEMUSHA_PYTHON=$(PYTHON) \
	  -DKAGEMUSHA_BUILD_TESTS=ON -DKAGEMUSHA_BUILD_PYTHON=ON
	cmake --build $(BUILD) -j$(JOBS)

test-native: build
	cd $(BUILD) && ctest --output-on-failure --no-tests=error -j$(JOBS)

test-python: build
	$(PYTHON) -m pytest -q tests

test: test-native test-python

addon: build
	$(PYTHON) tools/package_addon.py

# Default input: a short clip Blender renders of the project's own procedural
# scene (needs nothing outside the repository). VIDEO=path runs on your footage.
demo: build
ifeq ($(VIDEO),)
	bench/groundtruth --actor procedural --frames 0:48 --fps 24 --size 640x360 --cameras 1 -o $(DEMO_DIR)/input
	./kagemusha capture $(DEMO_DIR)/input/cam1.mp4 -o $(DEMO_DIR)/take \
	  --calib $(DEMO_DIR)/input/calibration.json --camera cam1
else
	./kagemusha capture "$(VIDEO)" -o $(DEMO_DIR)/take
endif
	./kagemusha info $(DEMO_DIR)/take
	./kagemusha export $(DEMO_DIR)/take --joints $(DEMO_DIR)/joints3d.json
	$(PYTHON) bench/init_overlays $(DEMO_DIR)/take -o $(DEMO_DIR)/poses.png
	./kagemusha render $(DEMO_DIR)/take -o $(DEMO_DIR)/new_view.mp4 --orbit 60 --elevation 10 --scale 0.5
	./kagemusha edit $(DEMO_DIR)/take --edits docs/examples/left_hand_forward.json -o $(DEMO_DIR)/edited
	./kagemusha render $(DEMO_DIR)/edited -o $(DEMO_DIR)/edited_view.mp4 --background room --scale 0.5
	@echo "demo: contact sheet at $(DEMO_DIR)/take/contact_sheet.png, tracked poses at $(DEMO_DIR)/poses.png, joints at $(DEMO_DIR)/joints3d.json, the double from a new viewpoint at $(DEMO_DIR)/new_view.mp4, the same with the left hand forward, filmed from the source camera in the room without the original person, at $(DEMO_DIR)/edited_view.mp4"

clean:
	rm -rf $(BUILD)
