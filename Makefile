# The README's commands. Everything sets itself up from scratch in .venv.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
STAMP := $(VENV)/.setup-done
export PYTHONUNBUFFERED := 1
export OMP_WAIT_POLICY ?= PASSIVE

.PHONY: setup test lint demo bench bench-quick clean kernel asan

setup: $(STAMP)

$(STAMP): pyproject.toml setup.py build_ext_config.py $(wildcard nbs_edge/splat/csrc/*.c nbs_edge/splat/csrc/*.h)
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip setuptools wheel
	$(PIP) install -q torch==2.13.0
	$(PIP) install -q -e '.[dev]'
	touch $(STAMP)

# rebuild the C kernel in place after editing nbs_edge/splat/csrc (setup builds it once)
kernel: setup
	$(PY) setup.py -q build_ext --inplace

# the kernel's tests against an AddressSanitizer build of the same sources (NBS_RASTER_LIBRARY, libasan preloaded)
ASAN_LIB := build/asan/_raster_kernel_asan.so
KERNEL_TESTS := tests/splat/test_native_project.py tests/splat/test_native_sh.py tests/splat/test_native_binning.py \
	tests/splat/test_kernel_paths.py tests/splat/test_kernel_gram.py tests/splat/test_kernel_abi.py \
	tests/splat/test_raster_kernel_vs_reference.py tests/splat/test_fused_losses.py tests/splat/test_raster_api.py \
	tests/fisher/test_hessian_exact.py tests/splat/test_native_validate.py
asan: setup
	mkdir -p $(dir $(ASAN_LIB))
	$(CC) -O1 -g -fsanitize=address -fno-omit-frame-pointer -std=c11 -fno-math-errno -fno-trapping-math \
		-ffp-contract=off -march=x86-64-v2 -fopenmp -shared -fPIC \
		$$($(PY) -c "import build_ext_config as b; print(' '.join(b.KERNEL_SOURCES))") -o $(ASAN_LIB) -lm
	NBS_RASTER_LIBRARY=$(ASAN_LIB) LD_PRELOAD=$$($(CC) -print-file-name=libasan.so) \
		ASAN_OPTIONS=detect_leaks=0:abort_on_error=1 $(PY) -c \
		"from nbs_edge.splat import kernel; assert kernel.available() and 'asan' in str(kernel.library_path()), kernel.load_error()"
	NBS_RASTER_LIBRARY=$(ASAN_LIB) LD_PRELOAD=$$($(CC) -print-file-name=libasan.so) \
		ASAN_OPTIONS=detect_leaks=0:abort_on_error=1 $(PY) -m pytest -q -p no:cacheprovider $(KERNEL_TESTS)

lint: setup
	$(VENV)/bin/ruff check nbs_edge hal drivers sims tests bench

test: setup lint
	$(PY) -m pytest -q

demo: setup
	$(VENV)/bin/nbs-edge run --mock --config examples/demo.toml --out runs/demo-$$(date +%Y%m%d-%H%M%S)

bench: setup
	$(PY) -m bench.all

bench-quick: setup
	$(PY) -m bench.all --quick

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
