# freehand_us_guide: `make test` builds and runs every test; `make demo` runs a simulated session.
SHELL := /bin/bash
.SHELLFLAGS := -eo pipefail -c
# Debian's /usr/bin/python3 has ROS; a pyenv python3 earlier on PATH does not.
export PATH := /usr/bin:/bin:/usr/sbin:/sbin:$(PATH)
export PYTHONNOUSERSITE := 1
PYTHON := /usr/bin/python3
WS := $(CURDIR)/ws
JOBS ?= 2
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
SETUP := source $(WS)/devel/setup.bash

APT_PACKAGES := \
  build-essential cmake catkin python3-catkin-pkg python3-rospkg python3-empy \
  ros-base-dev rosbash rosout python3-rospy python3-rostest python3-roslaunch python3-rosbag \
  python3-rosnode python3-rosservice python3-rostopic python3-rosunit python3-rosmaster \
  libroscpp-dev ros-message-generation ros-message-runtime python3-genmsg python3-genpy \
  python3-tf2-ros libtf2-ros-dev libtf2-eigen-dev python3-tf2-geometry-msgs tf2-tools \
  python3-std-msgs libstd-msgs-dev python3-std-srvs libstd-srvs-dev \
  python3-geometry-msgs libgeometry-msgs-dev python3-sensor-msgs libsensor-msgs-dev \
  python3-visualization-msgs libvisualization-msgs-dev \
  libpcl-dev libeigen3-dev libopencv-dev googletest libgtest-dev \
  python3-numpy python3-scipy python3-numba python3-yaml python3-opencv python3-nibabel \
  python3-matplotlib python3-pil python3-pytest python3-nose python3-flake8 catkin-lint \
  rviz xvfb xauth x11-utils imagemagick libgl1-mesa-dri \
  python3-diagnostic-msgs python3-rosgraph-msgs python3-crcmod python3-venv python3-pip \
  python3-dynamic-reconfigure libdynamic-reconfigure-config-init-mutex-dev python3-nav-msgs \
  python3-interactive-markers
# PyPI-only: pyigtl (OpenIGTLink) in ./.venv, which sees the Debian packages above (numpy, crcmod).
VENV := $(CURDIR)/.venv
PIP_PACKAGES := pyigtl==0.3.4

.PHONY: deps build test demo lint bench clean

deps:
	@missing=$$(dpkg-query -W -f='$${db:Status-Status} $${Package}\n' $(APT_PACKAGES) 2>/dev/null \
	  | awk '$$1 == "installed" {print $$2}' | sort > /tmp/fug-installed.$$$$; \
	  tr ' ' '\n' <<< "$(APT_PACKAGES)" | sed '/^$$/d' | sort | comm -23 - /tmp/fug-installed.$$$$; \
	  rm -f /tmp/fug-installed.$$$$); \
	if [ -n "$$missing" ]; then \
	  echo "deps: installing $$(echo $$missing | wc -w) Debian packages: $$(echo $$missing)"; \
	  $(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get update -q; \
	  $(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends $$missing < /dev/null; \
	else echo "deps: all $(words $(APT_PACKAGES)) Debian packages present"; fi
	@if ! $(VENV)/bin/python -c 'import pyigtl' 2>/dev/null; then \
	  echo "deps: $(VENV) (--system-site-packages) with $(PIP_PACKAGES)"; \
	  $(PYTHON) -m venv --system-site-packages $(VENV); \
	  $(VENV)/bin/python -m pip install -q --no-deps $(PIP_PACKAGES); \
	else echo "deps: $(VENV) has $(PIP_PACKAGES)"; fi

# A catkin workspace in ./ws with this repository linked into its src/: entry by entry, so that
# tools walking the package (roslaunch, rosrun, rostest) never loop back into ws/ itself.
PKG_LINK := $(WS)/src/freehand_us_guide
build:
	@mkdir -p $(PKG_LINK) results && touch $(WS)/CATKIN_IGNORE results/CATKIN_IGNORE   # keep catkin_lint out
	@find $(PKG_LINK) -maxdepth 1 -xtype l -delete   # links whose entry left the repository
	@for entry in $$(ls -A $(CURDIR)); do \
	  case $$entry in ws|results|.git|.venv) ;; \
	    *) [ "$$(readlink $(PKG_LINK)/$$entry)" = "$(CURDIR)/$$entry" ] || ln -sfn $(CURDIR)/$$entry $(PKG_LINK)/$$entry ;; \
	  esac; \
	done
	@fresh=$$([ -d $(WS)/devel/lib/python3/dist-packages ] || echo yes); \
	catkin_make -C $(WS) -j$(JOBS) -DCMAKE_BUILD_TYPE=Release -DPYTHON_EXECUTABLE=$(PYTHON) \
	  -DCATKIN_ENABLE_TESTING=ON > $(WS)/build.log 2>&1 || { tail -n 60 $(WS)/build.log; exit 1; }; \
	if [ -n "$$fresh" ]; then cmake $(WS)/build > /dev/null; fi   # see README: catkin's env cache trap
	@echo "build: ok (log: ws/build.log)"

# catkin_make run_tests exits 0 even when tests fail: the verdict comes from catkin_test_results.
test: deps build
	@rm -rf $(WS)/build/test_results
	@$(SETUP) && catkin_make -C $(WS) -j1 run_tests 2>&1 | tee $(WS)/test.log \
	  | grep -E --line-buffered '^(-- run_tests|\[ *(OK|FAILED|PASSED) *\]|\[ROSTEST\]|.*(passed|failed|error)( in |,))' || true
	@$(SETUP) && { catkin_test_results --all $(WS)/build/test_results || true; } > $(WS)/test_results.txt; \
	  tail -n 25 $(WS)/test_results.txt
	@summary=$$(grep -E '^Summary:' $(WS)/test_results.txt); \
	total=$$(sed -E 's/Summary: ([0-9]+) tests.*/\1/' <<< "$$summary"); \
	errors=$$(sed -E 's/.* ([0-9]+) errors.*/\1/' <<< "$$summary"); \
	failures=$$(sed -E 's/.* ([0-9]+) failures.*/\1/' <<< "$$summary"); \
	bad=$$((errors + failures)); \
	echo "tests: $$((total - bad)) passed, $$bad failed"; \
	[ "$$total" -gt 0 ] || { echo "test: no test ran"; exit 1; }; \
	[ "$$bad" -eq 0 ] || { $(PYTHON) test/print_failures.py $(WS)/build/test_results; exit 1; }   # CI keeps the tail

demo: deps build
	@$(SETUP) && rosrun freehand_us_guide demo $(DEMO_ARGS)

bench: build
	@$(SETUP) && for b in sim planner normals reconstruct analysis; do rosrun freehand_us_guide bench $$b; done

lint:
	catkin_lint -W2 .
	$(PYTHON) -m flake8 src test scripts

clean:
	rm -rf $(WS)
