# The two commands of the quickstart. Each one sets everything up first (idempotent).
.PHONY: setup demo test test-browser lock bench clean-demo reproduce-skills reproduce-policy

PY := .venv/bin/python

setup:
	@bash scripts/bootstrap.sh

## Build a small dataset end to end from sample videos, validate it, write a Rerun recording.
demo: setup
	@$(PY) -m uniskill_data.demo

## Run the test suite.
test: setup
	@$(PY) -m pytest -q

## The real-browser test of the Rerun view alone (Debian's chromium through playwright; make test runs it too).
test-browser: setup
	@$(PY) -m pytest -q tests/test_inspect_browser.py

## Re-resolve requirements.lock from pyproject.toml (needs network to PyPI).
lock: setup
	.venv/bin/uv pip compile pyproject.toml --extra dev --python-version 3.12 --python-platform x86_64-manylinux_2_28 \
	  --override overrides.txt --generate-hashes --no-header -o requirements.lock

## The benchmarks of the README's Performance section (each prints ratios against its own baseline).
bench: setup
	@$(PY) bench/build_throughput.py
	@$(PY) bench/source_throughput.py
	@$(PY) bench/depth_throughput.py
	@$(PY) bench/robosuite_demos.py
	@$(PY) bench/shard_parse.py
	@$(PY) bench/workers.py
	@$(PY) bench/ray_scaling.py
	@$(PY) bench/build_memory.py
	@$(PY) bench/curation_throughput.py
	@$(PY) bench/train_throughput.py
	@$(PY) bench/policy_throughput.py

## The skill-model proof on robosuite (README "The proof"): demos, build, two trainings, evaluation.
REPRO_OUT ?= reproduce_skills_out
reproduce-skills: setup
	@$(PY) bench/reproduce_skills.py --out $(REPRO_OUT)

clean-demo:
	rm -rf demo_out

## The policy experiment in robosuite (CPU-sized; bench/reproduce_policy.py --full is the GPU run).
reproduce-policy: setup
	@$(PY) bench/reproduce_policy.py
