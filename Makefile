# The two set-up commands of a fresh machine: `make demo` and `make test`.
# Both install what is missing (scripts/install-deps.sh), build, and lay out the samples.
BUILD ?= build
CMAKE_FLAGS ?= -DCMAKE_BUILD_TYPE=RelWithDebInfo -DVOLTREE_WERROR=ON
# ccache, where a developer has it, shares objects between checkouts; CI builds without it.
ifneq ($(shell command -v ccache),)
CMAKE_FLAGS += -DCMAKE_CXX_COMPILER_LAUNCHER=ccache -DCMAKE_C_COMPILER_LAUNCHER=ccache
export CCACHE_BASEDIR := $(abspath ..)
endif

.PHONY: all deps build check-deps samples test demo bench clean

all: build

deps:
	@bash scripts/install-deps.sh

build: deps
	@cmake -S . -B $(BUILD) -G Ninja $(CMAKE_FLAGS) >/dev/null
	@cmake --build $(BUILD) -j $$(nproc)

samples: deps
	@bash scripts/fetch-samples.sh

# Every package the build used must come from install-deps.sh (scripts/check-deps.sh).
check-deps: build
	@bash scripts/check-deps.sh $(BUILD)

test: build check-deps samples
	@cd $(BUILD) && ctest --output-on-failure -j 2

demo: build samples
	@bash scripts/demo.sh $(BUILD)

bench: build samples
	@bash bench/run_all.sh $(BUILD)

clean:
	rm -rf $(BUILD) out
