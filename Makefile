# outcome-bottleneck: set-up, lint and tests from a fresh clone.
#
#   make test    set up everything a fresh machine lacks, lint, cargo test, pytest
#   make lint    rustfmt, clippy -D warnings, ruff, mypy
#   make bench   the benchmarks that print JSON lines (bench/*.py) and criterion
#   make demo    corpus, CPU training, bundle, node + closed loop over 100 scenes,
#                summary and plots under runs/demo/ (about 15 minutes on 2 cores)
#   make study-small  the study (issue 9) at CI scale, configs/study/small.toml, into
#                runs/study-small/ (results/*.json, PNGs, results.md), then its output tests
#   make study   configs/study/study.toml (both corpora, 74 min measured on 2 cores) -> docs/results.md
#   make paper   configs/study/paper.toml (the paper's scale; a GPU or a long run) -> docs/results.md
#
# Nothing is installed by hand: `make` creates .venv (torch included, about
# 5.5 GB, installed once and reused), installs the Debian packages that headless
# MuJoCo rendering needs, builds the Rust crates and installs the bindings.

SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip
export PATH := $(CURDIR)/$(VENV)/bin:$(PATH)
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl
export PYTHONHASHSEED := 0

APT_PACKAGES := libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6
PY_SOURCES := py/data/src py/train/src py/sim/src crates/python/python crates/python/gen_surface.py tests bench
DEPS_STAMP := $(VENV)/.deps-stamp
PKGS_STAMP := $(VENV)/.pkgs-stamp

.PHONY: all setup apt venv bindings packages lint fmt test test-rust test-py bench demo clean \
	study-small study paper

all: test

setup: apt venv packages bindings

apt:
	@missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  $$SUDO apt-get update -q && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -q $$missing; \
	fi

venv: $(DEPS_STAMP)

$(DEPS_STAMP): requirements-dev.txt
	@[ -x $(PY) ] || python3 -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q -r requirements-dev.txt
	@touch $@

packages: $(PKGS_STAMP)

$(PKGS_STAMP): $(DEPS_STAMP) py/data/pyproject.toml py/train/pyproject.toml py/sim/pyproject.toml
	$(PIP) install -q --no-deps --no-build-isolation -e py/data -e py/train -e py/sim
	@touch $@

# The bindings are rebuilt every time (cargo makes it incremental).
bindings: $(DEPS_STAMP)
	$(PIP) install -q --no-deps --no-build-isolation --force-reinstall ./crates/python

fmt:
	cargo fmt --all
	$(VENV)/bin/ruff format $(PY_SOURCES)

# lint installs the bindings first: stubtest checks the stubs against the built module.
lint: $(DEPS_STAMP) bindings
	cargo fmt --all --check
	cargo clippy --workspace --all-targets -- -D warnings
	cargo run -q -p decision-node -- schemas --check crates/decision-node/schemas
	$(VENV)/bin/ruff check $(PY_SOURCES)
	$(VENV)/bin/mypy
	$(PY) crates/python/gen_surface.py --check
	$(PY) -m mypy.stubtest outcome_bottleneck

test-rust:
	cargo test --workspace

test-py: setup
	$(PY) -m pytest

test: setup lint test-rust test-py

bench: setup
	$(PY) bench/head_vs_torch.py
	cargo bench -p outcome-head --bench head

DEMO := runs/demo
DEMO_SCENES ?= 100

# Every step is rerun (the corpus resumes); `rm -rf runs/demo` starts over.
demo: setup
	cargo build --release -p decision-node
	mkdir -p $(DEMO)
	$(VENV)/bin/obsim generate --config configs/sim/demo.toml --out $(DEMO)/corpus --workers 2 --quiet
	$(VENV)/bin/obtrain fit --data $(DEMO)/corpus --config configs/train/demo.toml --out $(DEMO)/run \
	  --threads 2 --no-progress
	$(VENV)/bin/obtrain export --run $(DEMO)/run --out $(DEMO)/bundle
	$(VENV)/bin/obtrain acquisition --bundle $(DEMO)/bundle --data $(DEMO)/corpus --threads 2
	$(VENV)/bin/obtrain sense-threshold --bundle $(DEMO)/bundle --data $(DEMO)/corpus --quantile 0.9 \
	  --node-config configs/node.toml --out $(DEMO)/node.toml
	$(VENV)/bin/obtrain calibrate --bundle $(DEMO)/bundle --data $(DEMO)/corpus --protocol selected-action \
	  --alpha 0.2 --views policy
	rm -f $(DEMO)/decisions.mcap
	$(VENV)/bin/obtrain closed-loop --bundle $(DEMO)/bundle --config configs/sim/demo.toml \
	  --scenes $(DEMO_SCENES) --seed 0 --spawn-node target/release/decision-node \
	  --node-config $(DEMO)/node.toml --node-log $(DEMO)/decisions.mcap --out $(DEMO)/closed_loop.json --quiet \
	  | tee $(DEMO)/summary.txt
	target/release/decision-node inspect $(DEMO)/decisions.mcap | tee -a $(DEMO)/summary.txt
	target/release/decision-node replay $(DEMO)/decisions.mcap --bundle $(DEMO)/bundle | tee -a $(DEMO)/summary.txt
	$(PY) -m obsim.demo_plots $(DEMO)/closed_loop.json $(DEMO)
	sed 's/^sense_budget = .*/sense_budget = 0/' $(DEMO)/node.toml > $(DEMO)/node-nosense.toml
	rm -f $(DEMO)/nosense.mcap
	$(VENV)/bin/obtrain closed-loop --bundle $(DEMO)/bundle --config configs/sim/demo.toml \
	  --scenes $(DEMO_SCENES) --seed 0 --spawn-node target/release/decision-node \
	  --node-config $(DEMO)/node-nosense.toml --node-log $(DEMO)/nosense.mcap \
	  --out $(DEMO)/closed_loop_nosense.json --quiet > $(DEMO)/summary-nosense.txt
	$(VENV)/bin/obsim compare-sensing $(DEMO)/closed_loop.json $(DEMO)/closed_loop_nosense.json \
	  --out $(DEMO)/compare_sensing.json | tee -a $(DEMO)/summary.txt

STUDY_SMALL := runs/study-small

# Resumable: the corpora and the fits with an unchanged command line are reused.
study-small: setup
	$(VENV)/bin/obtrain study --config configs/study/small.toml --out $(STUDY_SMALL)
	OB_STUDY_SMALL_DIR=$(STUDY_SMALL) $(PY) -m pytest -q py/train/tests/test_study_small.py

study: setup
	$(VENV)/bin/obtrain study --config configs/study/study.toml --out runs/study

paper: setup
	$(VENV)/bin/obtrain study --config configs/study/paper.toml --out runs/paper

clean:
	cargo clean
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache

# Hardening (issue 18, docs/hardening.md). Neither target is part of `make test`.
#   make fuzz [FUZZ_S=60] [FUZZ_TARGETS="..."]  each cargo-fuzz target of fuzz/ for FUZZ_S seconds
#                (nightly toolchain and cargo-fuzz; new inputs go to fuzz/corpus/, crashes to
#                fuzz/artifacts/; the committed seeds are fuzz/seeds/)
#   make soak [SOAK_MIN=30] [SOAK_RATE=500]  decision-node soak against a release node, report in runs/soak/
.PHONY: fuzz soak

FUZZ_S ?= 60
FUZZ_TARGETS ?= latent_msg feedback_msg session bundle_dir calibration_json node_toml acquisition_json mcap_log
FUZZ_FLAGS ?= -rss_limit_mb=2048 -timeout=20 -print_final_stats=1

fuzz:
	@command -v cargo-fuzz >/dev/null || cargo install cargo-fuzz --locked
	cd fuzz && for t in $(FUZZ_TARGETS); do \
	  case $$t in node_toml) dict=dict/toml.dict;; mcap_log) dict=dict/mcap.dict;; \
	    latent_msg|feedback_msg|session) dict=;; *) dict=dict/json.dict;; esac; \
	  mkdir -p corpus/$$t artifacts/$$t; \
	  echo "fuzz: $$t for $(FUZZ_S) s"; \
	  CARGO_TARGET_DIR=target nice -n 5 cargo +nightly fuzz run $$t corpus/$$t seeds/$$t -- \
	    -max_total_time=$(FUZZ_S) -artifact_prefix=artifacts/$$t/ $${dict:+-dict=$$dict} $(FUZZ_FLAGS); \
	done

SOAK_MIN ?= 30
SOAK_RATE ?= 500

soak:
	cargo build --release -p decision-node
	mkdir -p runs/soak
	nice -n 5 target/release/decision-node soak --minutes $(SOAK_MIN) --rate $(SOAK_RATE) \
	  --log runs/soak/decisions.mcap --json runs/soak/report.json > runs/soak/report.line
