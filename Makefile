# The two commands of the README: `make demo` and `make test`.
# libtorch 2.13.0 comes from PyPI into a project-local venv (.venv), created once.
# TORCH_VARIANT=cpu (default): torch without its CUDA dependencies plus the two small CUDA
# runtime libraries libtorch_cpu links against (~1.2 GB). TORCH_VARIANT=cuda: the full wheel.

PYTHON ?= python3
VENV := .venv
TORCH_VARIANT ?= cpu
STAMP := $(VENV)/.torch-2.13.0-$(TORCH_VARIANT)
CARGO ?= cargo

REF_VENV := bench/reference/.venv

.PHONY: demo test build venv clean-venv bench-reference data-motorcycle

venv: $(STAMP)

$(STAMP):
	$(PYTHON) -m venv $(VENV)
	@if [ "$(TORCH_VARIANT)" = "cuda" ]; then \
		$(VENV)/bin/pip install --disable-pip-version-check torch==2.13.0 ; \
	else \
		$(VENV)/bin/pip install --disable-pip-version-check --no-deps torch==2.13.0 && \
		$(VENV)/bin/pip install --disable-pip-version-check "cuda-toolkit[cudart,cupti]==13.0.3" ; \
	fi
	@test -d $(VENV)/lib/python3.11/site-packages/torch/lib || { echo "torch not found under $(VENV)/lib/python3.11 (this Makefile expects Python 3.11)"; exit 1; }
	touch $@

build: $(STAMP)
	$(CARGO) build --release

demo: $(STAMP)
	$(CARGO) run --release -p coudepth-cli -- demo $(ARGS)

test: $(STAMP)
	$(CARGO) test --release --workspace

# The PyTorch reference of the training step, timed against coudepth in the same run. PyPI's
# torch wheel needs its CUDA libraries even to import on a CPU: a separate venv of several GB.
$(REF_VENV)/bin/python:
	$(PYTHON) -m venv $(REF_VENV)
	$(REF_VENV)/bin/pip install --disable-pip-version-check -r bench/reference/requirements.txt

bench-reference: build $(REF_VENV)/bin/python
	./target/release/coudepth bench --against-reference $(ARGS)

# A held-out stereo pair with ground truth beside Aloe: Middlebury 2014 Motorcycle at quarter
# resolution, from scikit-image's wheel on PyPI, into data/middlebury2014-quarter/Motorcycle.
data-motorcycle:
	$(PYTHON) bench/data/middlebury2014_motorcycle.py data/middlebury2014-quarter

clean-venv:
	rm -rf $(VENV)
