# Builds the native DDPG update (_ddpgnative, a torch C++ extension) for the venv's torch.
#
#   make PYTHON=<venv>/bin/python OUT=<build folder>
#
# The top-level Makefile (`make native`, part of `make setup`) passes the venv's Python and
# $(TORCS_LAB_CACHE)/agent. Beside the module it writes _ddpgnative.build: the torch version
# and the sources' sha256 it was built from (torcs_lab.agent.native refuses a build that does
# not match, and the pure-Python fused update takes over).
#
# No -march: the module runs on any x86-64; its hot loops carry GCC target_clones for
# x86-64-v3 (AVX2+FMA) and x86-64-v4 (AVX-512), picked by the CPU at load time.

PYTHON ?= $(abspath ../../../.venv/bin/python)
OUT ?= build
CXX ?= g++
CXXFLAGS ?= -O3 -g0 -std=c++20 -fPIC -fopenmp -fno-math-errno -Wall -Wextra -Wno-unused-parameter
SRC := ddpg_update.cpp
NAME := _ddpgnative

# torch folder, Python include folder, extension suffix, torch version, C++ ABI flag
INFO := $(shell $(PYTHON) -c "import os, sysconfig, torch; print(os.path.dirname(torch.__file__), sysconfig.get_paths()['include'], sysconfig.get_config_var('EXT_SUFFIX'), torch.__version__, int(torch._C._GLIBCXX_USE_CXX11_ABI))" 2>/dev/null)
TORCH_DIR := $(word 1,$(INFO))
PY_INC := $(word 2,$(INFO))
EXT := $(word 3,$(INFO))
TORCH_VERSION := $(word 4,$(INFO))
CXX11_ABI := $(word 5,$(INFO))
SO := $(OUT)/$(NAME)$(EXT)

.PHONY: all clean

all: $(SO)

$(SO): $(SRC) Makefile $(TORCH_DIR)/version.py
	@test -n "$(TORCH_DIR)" || { echo "native: no torch in $(PYTHON) (run: make venv)" >&2; exit 1; }
	@mkdir -p $(OUT)
	$(CXX) $(CXXFLAGS) -shared -DTORCH_EXTENSION_NAME=$(NAME) -DTORCH_API_INCLUDE_EXTENSION_H \
	    -D_GLIBCXX_USE_CXX11_ABI=$(CXX11_ABI) -I$(TORCH_DIR)/include \
	    -I$(TORCH_DIR)/include/torch/csrc/api/include -I$(PY_INC) -o $@.tmp $(SRC) \
	    -L$(TORCH_DIR)/lib -lc10 -ltorch -ltorch_cpu -ltorch_python -Wl,-rpath,$(TORCH_DIR)/lib
	@mv $@.tmp $@
	@{ echo "torch=$(TORCH_VERSION)"; echo "torch_dir=$(TORCH_DIR)"; \
	   echo "compiler=$$($(CXX) -dumpfullversion -dumpversion 2>/dev/null)"; \
	   echo "sources=$$(cat $(SRC) | sha256sum | cut -d' ' -f1)"; } > $(OUT)/$(NAME).build
	@echo "native: built $@"

clean:
	rm -f $(OUT)/$(NAME)*.so $(OUT)/$(NAME).build
