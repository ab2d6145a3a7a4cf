# TU-3 Follow. `make demo` and `make test` each set up .venv if needed, install, and run.
# Two installs into the same .venv, both from hashed lock files (requirements/, made by `make lock`
# from pyproject's ranges): `make demo` needs only the runtime set plus the `plots` extra; `make test`
# and the training targets install the developer set on top (`dev` + `train` + `plots`: pytest, mypy,
# playwright, torch CPU, OpenCV contrib). So every machine gets the same files whatever day it installs.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
RUNTIME := $(VENV)/.installed-runtime
SHARED  ?= ../shared
OUT     ?= out
# The locks (see README, "Upgrading dependencies"). The Pi's own, requirements/runtime-aarch64.txt, is
# used by deploy/install.sh and deploy/emulate-pi.sh.
RUNTIME_LOCK := requirements/runtime-x86_64.txt
DEV_LOCK     := requirements/dev-x86_64.txt
CONTRIB_LOCK := requirements/opencv-contrib-x86_64.txt
PI_LOCK      := requirements/runtime-aarch64.txt
# --require-hashes: a file whose hash is not in the lock is refused, wherever it comes from.
PIP_LOCKED   := $(BIN)/pip install -q --require-hashes
# ../shared's clips when they are there, else nothing: the commands then use the project's own
# rendered set (`tu3-follow dataset render`, made on first use in ~/.cache/tu3-follow).
SOT       := $(if $(wildcard $(SHARED)/data/sot/.),--dataset $(SHARED)/data/sot)
SOT_DATA  := $(if $(wildcard $(SHARED)/data/sot/.),--data $(SHARED)/data/sot)
SOT_EXTRA := $(if $(wildcard $(SHARED)/data/sot_extra/.),--extra $(SHARED)/data/sot_extra) \
             $(if $(wildcard $(SHARED)/data/sot_more/.),--extra $(SHARED)/data/sot_more)

.PHONY: demo test test-latest lock lint typecheck unit bench robust soak train model valset testset aerialset install install-runtime clean peers-opencv sysdeps

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip wheel setuptools

# What the service and the demo need: the runtime set and the plots, nothing for tests or training.
# The project itself goes in with --no-deps: its dependencies are the lock's, not a fresh resolve.
# A venv that already holds the developer set keeps it (its OpenCV contrib wheel must not be swapped
# back for the plain one), so there this only brings the developer set up to date.
$(RUNTIME): pyproject.toml $(RUNTIME_LOCK) | $(BIN)/python
	@if [ -f $(STAMP) ]; then $(MAKE) --no-print-directory $(STAMP); \
	else $(PIP_LOCKED) -r $(RUNTIME_LOCK) && $(BIN)/pip install -q --no-deps -e .; fi
	@touch $(RUNTIME)

# Everything a developer machine needs: runtime, dev tools, training (CPU torch from local disk:
# the lock pins torch==2.13.0+cpu with that file's hash), then the OpenCV swap for the peer trackers
# (see README, "OpenCV and the peer trackers").
$(STAMP): pyproject.toml $(DEV_LOCK) $(CONTRIB_LOCK) | $(BIN)/python
	$(PIP_LOCKED) -r $(DEV_LOCK)
	$(BIN)/pip install -q --no-deps -e .
	$(MAKE) --no-print-directory peers-opencv
	touch $(STAMP)
	@touch $(RUNTIME)

install: $(STAMP)
install-runtime: $(RUNTIME)

# KCF, CSRT, MIL, MOSSE and MedianFlow live only in opencv-contrib-python-headless. Both wheels
# install the same `cv2` package, so the contrib build replaces the plain one (same version: a test
# checks the two locks agree) rather than sitting beside it; --force-reinstall because uninstalling
# the plain wheel removed files the contrib wheel shares. --no-deps: its one dependency, numpy, is
# already the lock's. The Pi keeps the plain wheel: BOBBY2 and NanoTrack need only core OpenCV.
# CONTRIB_REQ is the hashed lock; `make test-latest` passes the version pip just chose instead.
CONTRIB_REQ ?= --require-hashes -r $(CONTRIB_LOCK)
peers-opencv: | $(BIN)/python
	@if $(BIN)/pip show -q opencv-python-headless >/dev/null 2>&1; then \
	  $(BIN)/pip uninstall -q -y opencv-python-headless && \
	  $(BIN)/pip install -q --no-deps --force-reinstall $(CONTRIB_REQ); \
	fi
	@$(BIN)/python -c "import cv2; assert hasattr(cv2, 'TrackerCSRT'), 'opencv contrib missing'; print('OpenCV', cv2.__version__, 'with contrib trackers')"

# Refresh every lock from pyproject's ranges: the newest versions they allow, today (uv, from the
# developer set). uv resolves for the Pi (aarch64, glibc 2.36 = bookworm, CPython 3.11, wheels only:
# nothing may need compiling there) from this x86 machine. PyPI only, plus /opt/wheels for the CPU
# torch (PyPI's torch is the CUDA build: gigabytes). The developer and Pi sets are constrained to the
# x86 runtime lock, so a package shared by two locks has one version. LOCK_ARGS: e.g.
# `--upgrade-package numpy` with LOCK_UPGRADE= to move one package and keep the other pins.
UV           ?= $(BIN)/uv
LOCK_UPGRADE ?= --upgrade
LOCK_ARGS    ?=
UV_LOCK = $(UV) pip compile --quiet --generate-hashes --python-version 3.11 --no-header \
          --index-url https://pypi.org/simple $(LOCK_UPGRADE) $(LOCK_ARGS)
lock: | $(BIN)/python
	@[ -x $(UV) ] || { echo "no $(UV): make install first (uv is in the dev set)"; exit 1; }
	@mkdir -p requirements
	$(UV_LOCK) --python-platform x86_64-manylinux_2_36 pyproject.toml --extra plots -o $(RUNTIME_LOCK)
	$(UV_LOCK) --python-platform x86_64-manylinux_2_36 pyproject.toml --extra dev --extra train --extra plots \
	  -c $(RUNTIME_LOCK) --find-links /opt/wheels --emit-find-links -o $(DEV_LOCK)
	$(UV_LOCK) --python-platform aarch64-manylinux_2_36 --only-binary :all: pyproject.toml \
	  -c $(RUNTIME_LOCK) -o $(PI_LOCK)
	@ver=$$(sed -n 's/^opencv-python-headless==\([^ ]*\).*/\1/p' $(DEV_LOCK)); \
	echo "opencv-contrib-python-headless==$$ver" | $(UV_LOCK) --python-platform x86_64-manylinux_2_36 \
	  --no-deps - -o $(CONTRIB_LOCK)
	@echo "locks refreshed: run make test (and make test-latest), then commit requirements/"

# Debian tools some tests use: systemd-analyze (unit verification), Chromium (the browser view's
# end-to-end test, driven by Playwright with executable_path; no browser download) and GStreamer with
# the elements QGroundControl decodes its UDP H.264 video with (the video stream's receiver test).
# Installed when running as root with apt-get (CI, the dev machines); elsewhere those tests skip and say why.
SYSDEPS_BIN := /usr/bin/systemd-analyze /usr/bin/chromium /usr/bin/gst-launch-1.0
SYSDEPS_DEB := systemd chromium gstreamer1.0-tools gstreamer1.0-plugins-base gstreamer1.0-plugins-good gstreamer1.0-libav
sysdeps:
	@missing=""; for b in $(SYSDEPS_BIN); do [ -x $$b ] || missing="$$missing $$b"; done; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    echo "installing Debian packages for:$$missing"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(SYSDEPS_DEB) >/dev/null; \
	  else echo "note:$$missing missing and not root: the tests that need them will skip"; fi; \
	fi

demo: $(RUNTIME)
	$(BIN)/tu3-follow sim --demo --out $(OUT)/demo

lint: $(STAMP)
	$(BIN)/ruff check app drivers tracker sim_harness tests
	$(BIN)/lint-imports

typecheck: $(STAMP)
	$(BIN)/mypy app drivers tracker sim_harness

unit: $(STAMP)
	$(BIN)/python -m pytest -q -p no:cacheprovider

test: sysdeps lint typecheck unit

# Drift found on purpose: a throwaway venv with the newest versions pyproject's ranges allow (no lock),
# then the same lint, types and tests. Run it before `make lock`; it prints what is newer than the lock.
LATEST ?= /tmp/tu3-follow-latest
test-latest: sysdeps
	rm -rf $(LATEST)
	$(PY) -m venv $(LATEST)
	$(LATEST)/bin/pip install -q --upgrade pip
	$(LATEST)/bin/pip install -q -e '.[dev,train,plots]'
	@ver=$$($(LATEST)/bin/python -c "import importlib.metadata as m; print(m.version('opencv-python-headless'))"); \
	$(MAKE) --no-print-directory VENV=$(LATEST) CONTRIB_REQ="opencv-contrib-python-headless==$$ver" peers-opencv
	@$(LATEST)/bin/python -c "import importlib.metadata as m, re, sys; \
	lock = dict(re.findall(r'^([A-Za-z0-9._-]+)==([^ ]+)', open(sys.argv[1]).read(), re.M)); \
	now = {d.metadata['Name'].lower().replace('_', '-'): d.version for d in m.distributions()}; \
	new = [f'{k} {v} -> {now[k]}' for k, v in sorted(lock.items()) if k in now and now[k] != v]; \
	print('newer than $(DEV_LOCK):', ', '.join(new) or 'nothing')" $(DEV_LOCK)
	touch $(LATEST)/.installed $(LATEST)/.installed-runtime
	$(MAKE) --no-print-directory VENV=$(LATEST) lint typecheck unit

bench: $(STAMP)
	$(BIN)/tu3-follow bench $(SOT) --trackers bobby2,bobby2-int8,nano,vittrack,csrt --json $(OUT)/bench.json

# The robust protocol (README, "Tracker: evaluation"): 15 runs per video (OTB SRE shifts/scales + TRE
# starts), intervals against NanoTrack, on the aerial test split and on validation. Finished runs are
# cached in ~/.cache/tu3-follow/robust: a re-run after a runtime change recomputes only that tracker.
ROBUST_TRACKERS ?= bobby2,bobby2-int8,nano,vittrack
ROBUST_WORKERS  ?= 2
ROBUST := --robust --baseline nano --trackers $(ROBUST_TRACKERS) --workers $(ROBUST_WORKERS)
robust: $(STAMP)
	nice -n 10 $(BIN)/tu3-follow eval --dataset $(SHARED)/data/sot_more --split aerial $(ROBUST) \
		--report $(OUT)/robust-aerial.json
	nice -n 10 $(BIN)/tu3-follow eval --dataset $(SHARED)/data/sot --dataset $(SHARED)/data/sot_extra \
		--dataset $(SHARED)/data/sot_more --split validation $(ROBUST) --report $(OUT)/robust-validation.json

# The real `run` service on footage (car16_2, else the procedural scene) against the mock vehicle for
# SOAK_S seconds at SOAK_FPS, four times (recorder off/on x video off/on): RSS idle/peak/end, setpoints/s,
# the latency per stage (capture -> read -> tracked -> decided -> sent -> each sink -> zenoh received;
# p50/p99/max ms, wall and CPU) as a table, where the RSS goes.
SOAK_S ?= 300
SOAK_FPS ?= 30
soak: $(STAMP)
	$(BIN)/tu3-follow soak --seconds $(SOAK_S) --fps $(SOAK_FPS) --matrix --shared $(SHARED) --breakdown --json $(OUT)/soak.json

# The shipped bobby2_pi recipe (tracker/models/MODEL_CARD.md): train with snapshots, then `make model`.
train: $(STAMP)
	$(BIN)/tu3-follow train --config pi $(SOT_DATA) $(SOT_EXTRA) --out runs/more191 \
		--minutes 30 --seed 0 --search-size 191 --fusion mean --validate-minutes 2.5 --keep-snapshots

# Score every snapshot of `make train` with the runtime on the validation cut-away set, ship the best F.
model: $(STAMP) valset
	$(BIN)/tu3-follow export --select-from runs/more191 --valset runs/valset --box-from first \
		--out tracker/models/bobby2_pi --int8 --calib $(SHARED)/data/sot

valset: $(STAMP)
	$(BIN)/tu3-follow testset --split validation --source $(SHARED)/data/sot --out runs/valset

testset: $(STAMP)
	$(BIN)/tu3-follow testset --split test --source $(SHARED)/data/sot_extra --out runs/testset

# The aerial test split of ../shared/data/sot_more (tracker/training/split.py AERIAL_TEST_VIDEOS).
aerialset: $(STAMP)
	$(BIN)/tu3-follow testset --split aerial --source $(SHARED)/data/sot_more --out runs/aerialset

clean:
	rm -rf $(VENV) $(OUT) build *.egg-info
