# The project's CI: the same script the maintainers' CI runs on a clean clone
# (installs the package with its test extra, runs the README's test command,
# ruff, and the offline Sphinx build with warnings as errors).
name: CI

on:
  push:
    branches: [main]
  pull_request:

jobs:
  ci:
    runs-on: ubuntu-latest
    timeout-minutes: 90
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
      - name: Install, test, lint, build the docs
        run: bash .ci/run
