# The two set-up commands of a fresh machine: `make demo` and `make test`.
# Both install what is missing (scripts/install-deps.sh), build, and lay out the samples.
BUILD ?= build
CMAKE_FLAGS ?= -DCMAKE_BUILD_TYPE=RelWithDebInfo -DVOLTREE_WERROR=ON

.PHONY: all deps build samples test demo bench clean

all: build

deps:
	@bash scripts/install-deps.sh

build: deps
	@cmake -S . -B $(BUILD) -G Ninja $(CMAKE_FLAGS) >/dev/null
	@cmake --build $(BUILD) -j $$(nproc)

samples: deps
	@bash scripts/fetch-samples.sh

test: build samples
	@cd $(BUILD) && ctest --output-on-failure -j 2

demo: build samples
	@bash scripts/demo.sh $(BUILD)

bench: build samples
	@bash bench/run_all.sh $(BUILD)

clean:
	rm -rf $(BUILD) out
