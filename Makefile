# The two set-up commands of a fresh machine: `make demo` and `make test`.
# Both install what is missing (scripts/install-deps.sh), build, and lay out the samples.
BUILD ?= build
CMAKE_FLAGS ?= -DCMAKE_BUILD_TYPE=RelWithDebInfo -DVOLTREE_WERROR=ON
# ccache, where a developer has it, shares objects between checkouts; CI builds without it.
ifneq ($(shell command -v ccache),)
CMAKE_FLAGS += -DCMAKE_CXX_COMPILER_LAUNCHER=ccache -DCMAKE_C_COMPILER_LAUNCHER=ccache
export CCACHE_BASEDIR := $(abspath ..)
endif

.PHONY: all deps build check-deps samples test demo bench clean fuzz test-asan test-tsan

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

# make fuzz: the libFuzzer targets of fuzz/ (clang-14, ASan + UBSan) in their own build
# directory, each run for FUZZ_SECONDS (default 60); not part of make test.
FUZZ_BUILD ?= build-fuzz
FUZZ_SECONDS ?= 60
fuzz: samples
	@bash scripts/install-deps.sh --fuzz
	@CC=clang-14 CXX=clang++-14 cmake -S . -B $(FUZZ_BUILD) -G Ninja $(CMAKE_FLAGS) -DVOLTREE_WERROR=OFF -DVOLTREE_FUZZ=ON >/dev/null
	@cmake --build $(FUZZ_BUILD) --target fuzz_all -j $$(nproc)
	@bash fuzz/run.sh $(FUZZ_BUILD) $(FUZZ_SECONDS)

# make test-asan: everything built with ASan + UBSan in build-asan/, and the test suites
# run there (scripts/test-asan.sh says which, and what is suppressed).
# The sanitized builds build what the tests run (every suite and the programs they start),
# not the benchmarks.
TEST_SUITES = storage_tests client_tests daemon_tests render_tests integration_tests \
  compare_tests view_tests mpi_tests
ASAN_BUILD ?= build-asan
ASAN_TARGETS = voltreed voltree voltree-mpi voltree_dicom $(TEST_SUITES)
test-asan: samples
	@cmake -S . -B $(ASAN_BUILD) -G Ninja $(CMAKE_FLAGS) -DVOLTREE_SANITIZE=ON >/dev/null
	@cmake --build $(ASAN_BUILD) -j $$(nproc) --target $(ASAN_TARGETS)
	@bash scripts/test-asan.sh $(ASAN_BUILD)

# make test-tsan: the daemon, client and integration suites (and the voltreed and voltree
# they start), and the render suites that run threads of their own, built with
# ThreadSanitizer in build-tsan/ (scripts/test-tsan.sh).
TSAN_BUILD ?= build-tsan
TSAN_TARGETS = voltreed voltree daemon_tests client_tests integration_tests render_tests
test-tsan: samples
	@cmake -S . -B $(TSAN_BUILD) -G Ninja $(CMAKE_FLAGS) -DVOLTREE_TSAN=ON >/dev/null
	@cmake --build $(TSAN_BUILD) -j $$(nproc) --target $(TSAN_TARGETS)
	@bash scripts/test-tsan.sh $(TSAN_BUILD)

clean:
	rm -rf $(BUILD) $(FUZZ_BUILD) $(ASAN_BUILD) $(TSAN_BUILD) out
