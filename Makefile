# Shortcuts; the README's two commands are the reference.
.PHONY: install test test-all lint table1 bench docs

install:
	pip install torch==2.13.0 && pip install -e ".[dev]"

test:
	python -m pytest

test-all:
	python -m pytest -m ""

lint:
	ruff check . && ruff format --check .

table1:
	octscan table1 --figure figures/fig4.png

bench:
	octscan bench

docs:
	mkdocs build --strict
