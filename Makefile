# Set-up is part of every target: a fresh clone needs only `make demo` or `make test`.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# the CPU wheel; a looser requirement would pull a multi-GB CUDA build
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[test,cluster]"
	touch $(STAMP)

.PHONY: install demo test bench
install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/uwdepth predict data_samples/underwater/rgb --out out/demo/predict --overwrite
	$(VENV)/bin/uwdepth predict data_samples/underwater/rgb/0000.png --sparse data_samples/underwater/sparse/0000.csv --out out/demo/predict_metric --overwrite
	$(VENV)/bin/uwdepth prior data_samples/underwater/rgb --method all --out out/demo/priors --overwrite
	$(VENV)/bin/uwdepth inspect data_samples/underwater/rgb/0000.png --depth data_samples/underwater/depth/0000.tif --out out/demo/inspect_0000.png --overwrite
	$(VENV)/bin/uwdepth evaluate --data data_samples/underwater --methods all,fused,rgb,prior,hard-fusion,soft-fusion --align lstsq --out out/demo/eval --overwrite

test: $(STAMP)
	$(PY) -m pytest

bench: $(STAMP)
	$(PY) bench/bench_priors.py
