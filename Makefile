# dsnvo set-up. `make demo` and `make test` work on a fresh machine:
# they install the system library Open3D needs (libusb-1.0, Debian/Ubuntu),
# create .venv, install the CPU build of PyTorch and dsnvo, then run.
# `make test` also installs Debian's chromium for the report-rendering tests
# (tolerant of failure: without it those tests are skipped with the reason).
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.dsnvo-installed
TORCH  ?= torch==2.13.0
# The library versions the published figures were measured with; `make clean setup CONSTRAINTS=`
# installs the newest releases instead.
CONSTRAINTS ?= constraints.txt
PIP_C  := $(if $(CONSTRAINTS),-c $(CONSTRAINTS))

.PHONY: setup browser demo test bench docs clean

setup: $(STAMP)

$(STAMP): pyproject.toml $(CONSTRAINTS)
	@if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0.so.0; then \
	  if command -v apt-get >/dev/null 2>&1; then \
	    SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	    $$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq libusb-1.0-0; \
	  else echo "install libusb-1.0 with your package manager (Open3D needs it)"; exit 1; fi; \
	fi
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "$(TORCH)" $(PIP_C)
	$(PY) -m pip install -q -e ".[dev]" $(PIP_C)
	touch $(STAMP)

demo: setup
	$(VENV)/bin/dsnvo demo

# Headless browser of the report tests (tests/viz); never fails the build.
browser:
	@if ! command -v chromium >/dev/null 2>&1; then \
	  if command -v apt-get >/dev/null 2>&1; then \
	    SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	    ( $$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq chromium ) >/dev/null 2>&1 \
	      || echo "chromium could not be installed: the browser tests of the HTML report will be skipped"; \
	  else echo "no apt-get: install chromium to run the browser tests of the HTML report (skipped otherwise)"; fi; \
	fi

test: setup browser
	OMP_NUM_THREADS=2 $(PY) -m pytest -q tests

# Regenerates every block of BENCHMARKS.md at HEAD; each benchmark writes its own block with
# the commit it measured (benchmarks/_doc.py).
bench: setup
	OMP_NUM_THREADS=1 $(PY) benchmarks/results.py
	OMP_NUM_THREADS=1 $(PY) benchmarks/results.py --preset cnn-svo
	OMP_NUM_THREADS=1 $(PY) benchmarks/deviations.py
	OMP_NUM_THREADS=1 $(PY) benchmarks/real_clips.py
	OMP_NUM_THREADS=1 $(PY) benchmarks/height_scale.py
	$(PY) benchmarks/depth_quality.py
	OMP_NUM_THREADS=1 $(PY) benchmarks/accuracy.py
	$(PY) benchmarks/speed.py
	OMP_NUM_THREADS=1 $(PY) benchmarks/long_drive.py
	OMP_NUM_THREADS=1 $(PY) benchmarks/adapt.py
	OMP_NUM_THREADS=1 $(PY) benchmarks/long_drive.py --size 640x192 --block long_drive_640

# The generated configuration reference (tests/docs checks that it is current).
docs: setup
	$(VENV)/bin/dsnvo config doc --out docs/configuration.md

clean:
	rm -rf $(VENV) .pytest_cache
