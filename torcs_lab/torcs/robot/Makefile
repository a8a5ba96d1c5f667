# Builds the torcslab robot module (torcslab.so) against the TORCS 1.3.7 headers.
#
#   make INCLUDE=<headers>/include OUT=<build folder>
#
# The top-level Makefile passes the cached headers and $(TORCS_LAB_CACHE)/robot.
# Besides the module it writes torcslab.build: which headers and library folder
# the module was built against and a `source=<sha256>  <file>` line per source file and
# this Makefile (torcs-lab doctor compares them with the install and the sources).

INCLUDE ?= $(HOME)/.cache/torcs-lab/headers/include
OUT ?= build
TORCS_LIB ?= /usr/lib/x86_64-linux-gnu/torcs/lib
CXX ?= g++
CC ?= gcc
CXXFLAGS ?= -O2 -g0 -fPIC -Wall -Wextra -Wno-unused-parameter -std=c++17
SRCS := torcslab.cpp geometry.cpp telemetry.cpp
HDRS := geometry.h telemetry.h

.PHONY: all clean

# The Python speed-up is built for the project's venv when it exists (optional).
PYTHON ?= $(abspath ../../../.venv/bin/python)
PY_EXT := $(shell test -x $(PYTHON) && $(PYTHON) -c "import sysconfig; print(sysconfig.get_config_var('EXT_SUFFIX'))" 2>/dev/null)
PY_INC := $(shell test -x $(PYTHON) && $(PYTHON) -c "import sysconfig, numpy; print('-I' + sysconfig.get_paths()['include'], '-I' + numpy.get_include())" 2>/dev/null)
SCRFAST := $(if $(and $(PY_EXT),$(PY_INC)),$(OUT)/_scrfast$(PY_EXT))

all: $(OUT)/torcslab.so $(OUT)/libscrparse.so $(SCRFAST)

ifneq ($(SCRFAST),)
$(SCRFAST): scrfast.c scrparse.c Makefile
	@mkdir -p $(OUT)
	$(CC) -O2 -fPIC -shared -Wall -Wno-unused-parameter $(PY_INC) -o $@.tmp scrfast.c
	@mv $@.tmp $@
endif

$(OUT)/libscrparse.so: scrparse.c Makefile
	@mkdir -p $(OUT)
	$(CC) -O2 -fPIC -shared -Wall -o $@.tmp scrparse.c
	@mv $@.tmp $@

$(OUT)/torcslab.so: $(SRCS) $(HDRS) Makefile
	@mkdir -p $(OUT)
	@test -f $(INCLUDE)/robot.h || { echo "robot: no TORCS headers in $(INCLUDE) (run: make headers)" >&2; exit 1; }
	$(CXX) $(CXXFLAGS) -shared -I$(INCLUDE) -o $@.tmp $(SRCS) \
	    -L$(TORCS_LIB) -lrobottools -ltgf -Wl,-rpath,$(TORCS_LIB)
	@mv $@.tmp $@
	@{ echo "headers=$$(cat $(INCLUDE)/.source 2>/dev/null || echo unknown)"; \
	   echo "include=$(INCLUDE)"; echo "torcs_lib=$(TORCS_LIB)"; \
	   echo "compiler=$$($(CXX) -dumpfullversion -dumpversion 2>/dev/null)"; \
	   sha256sum $(SRCS) $(HDRS) Makefile | sed 's/^/source=/'; } > $(OUT)/torcslab.build
	@echo "robot: built $@"

clean:
	rm -f $(OUT)/torcslab.so $(OUT)/torcslab.build $(OUT)/libscrparse.so $(OUT)/_scrfast*.so
