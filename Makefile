# The two commands the README names: `make demo` and `make test`.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
DEMO   ?= demo_out
PYTHON ?= python3

.PHONY: setup test demo bench clean

setup: $(STAMP)

# open3d needs the system library libusb-1.0; install it when it is missing and apt is there.
$(STAMP): pyproject.toml
	@if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0; then \
	  if command -v apt-get >/dev/null 2>&1; then \
	    echo "installing libusb-1.0-0 (needed by open3d)"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0; \
	  else echo "warning: libusb-1.0 not found and apt-get unavailable; open3d may fail"; fi; \
	fi
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	@touch $@

test: setup
	$(PY) -m pytest -q

# The whole geometric pipeline on freshly rendered data: a mapper run (two laps, loop closing)
# saved as a map; another day's run (other seed: other offsets, light, moved furniture)
# relocalized in it with stereo and with one camera; the topological map; dense depth.
demo: setup
	$(VENV)/bin/vslam synth --world living_room --laps 2 --fps 10 --kitti --force --out $(DEMO)/living_room
	$(VENV)/bin/vslam info $(DEMO)/living_room
	$(VENV)/bin/vslam map $(DEMO)/living_room --out $(DEMO)/map --force
	$(VENV)/bin/vslam map-info $(DEMO)/map/saved.map
	$(VENV)/bin/vslam synth --world living_room --laps 1 --fps 10 --seed 5 --world-seed 0 --force --out $(DEMO)/living_room_day2
	$(VENV)/bin/vslam relocalize $(DEMO)/living_room_day2 --map $(DEMO)/map/saved.map --out $(DEMO)/reloc_stereo --force
	$(VENV)/bin/vslam relocalize $(DEMO)/living_room_day2 --map $(DEMO)/map/saved.map --mono --out $(DEMO)/reloc_mono --force
	$(VENV)/bin/topomap build --map $(DEMO)/map/saved.map --runs $(DEMO)/reloc_stereo $(DEMO)/reloc_mono --out $(DEMO)/topomap --force
	$(VENV)/bin/topomap show $(DEMO)/topomap
	$(VENV)/bin/vslam depth $(DEMO)/living_room --out $(DEMO)/depth --every 50 --force
	$(PY) tools/make_strip.py --sequence $(DEMO)/living_room --out $(DEMO)/strip.png
	@echo "demo done: see $(DEMO)/"

bench: setup
	$(PY) tools/bench_synth.py --out bench_out
	$(PY) tools/bench_stereo.py --out bench_out
	$(PY) tools/bench_holefill.py --out bench_out
	$(PY) tools/bench_posegraph.py --out bench_out
	$(PY) tools/bench_mapfile.py --out bench_out

clean:
	rm -rf $(DEMO) bench_out .pytest_cache
