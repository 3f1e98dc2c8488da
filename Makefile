# ovsg developer tasks. `make help` lists them.
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
# torch is pinned: an unpinned torch pulls several GB of CUDA wheels. 2.14.1 is the release that
# open_clip's torchvision (0.29.1) pairs with; both install from the local wheel cache here.
TORCH_PINS := torch==2.14.1 torchvision==0.29.1

.DEFAULT_GOAL := help

help: ## list the targets
	@grep -E '^[a-zA-Z_-]+:.*?## ' $(MAKEFILE_LIST) | awk 'BEGIN{FS=":.*?## "}{printf "  %-12s %s\n", $$1, $$2}'

system-deps: ## apt packages (open3d needs libusb; libgomp for OpenMP; chromium for the viewer's browser test)
	@if ! ldconfig -p | grep -q libusb-1.0.so.0 || ! ldconfig -p | grep -q libgomp.so.1 || ! test -x /usr/bin/chromium; then \
	  (apt-get update -qq && apt-get install -y -qq libusb-1.0-0 libgomp1 chromium) || \
	  { echo "install libusb-1.0-0, libgomp1 and chromium (apt) and re-run"; exit 1; }; fi

venv: system-deps ## create .venv and install ovsg with everything (CPU torch pins)
	@test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip 'setuptools>=77'
	$(PY) -m pip install -q $(TORCH_PINS)
	$(PY) -m pip install -q -e '.[all,dev]' $(TORCH_PINS)

redis: ## start a local Redis on 127.0.0.1:6379 unless one answers
	@redis-cli -h 127.0.0.1 -p 6379 ping >/dev/null 2>&1 || \
	  { command -v redis-server >/dev/null || (apt-get update -qq && apt-get install -y -qq redis-server); \
	    redis-server --daemonize yes --bind 127.0.0.1 --port 6379 --save "" --appendonly no; sleep 1; \
	    redis-cli -h 127.0.0.1 -p 6379 ping; }

proto: ## regenerate the checked-in gRPC stubs from proto/ovsg/v1
	$(PY) -m grpc_tools.protoc -Iproto --python_out=services --grpc_python_out=services \
	  --pyi_out=services proto/ovsg/v1/*.proto

bench-deps: ## apt packages the benchmarks need (PCL 1.13 for bench/segmentation.py and bench/lccp.py)
	@pkg-config --exists 'pcl_segmentation >= 1.13' 2>/dev/null || \
	  (apt-get update -qq && apt-get install -y -qq libpcl-dev pkg-config g++)

bench: venv bench-deps ## run every benchmark (prints numbers and ratios; see bench/*.py)
	OMP_NUM_THREADS=1 $(PY) bench/segmentation.py
	OMP_NUM_THREADS=1 $(PY) bench/lccp.py
	OMP_NUM_THREADS=1 $(PY) bench/mapping.py
	OMP_NUM_THREADS=1 $(PY) bench/crops.py
	OMP_NUM_THREADS=1 $(PY) bench/relations.py
	OMP_NUM_THREADS=1 $(PY) bench/recovery.py --redkitchen
	OMP_NUM_THREADS=1 $(PY) bench/live.py
	OMP_NUM_THREADS=1 $(PY) bench/view_budget.py
	OMP_NUM_THREADS=1 $(PY) bench/keyframes.py
	$(PY) bench/encoder.py

viewer: ## rebuild the viewer bundle (three.js + esbuild from npm) into services/ovsg/query/viewer_static
	cd viewer && npm ci --no-audit --no-fund && npm run build

lint: venv ## ruff (lint + format) and mypy
	$(VENV)/bin/ruff check services tests clients bench scripts
	$(VENV)/bin/ruff format --check services tests clients bench scripts
	$(VENV)/bin/mypy services/ovsg clients/python/ovsg_client

test: venv redis ## set up and run the whole test suite
	OMP_NUM_THREADS=1 $(VENV)/bin/pytest -q

test-images: venv redis ## the per-role dependency sets with torch, each from a fresh venv (slow)
	OMP_NUM_THREADS=1 $(VENV)/bin/pytest -q -m images tests/e2e/test_roles.py

demo: venv ## start the embedded server, upload a synthetic scene, ask "where is a place to sit"
	OMP_NUM_THREADS=1 $(PY) scripts/demo.py

.PHONY: help system-deps venv redis proto bench-deps bench viewer lint test test-images demo
