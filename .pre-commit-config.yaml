# The style and type checks of tools/test.sh, before each commit: `pre-commit install` once.
# Local hooks only: they run the tools requirements-dev.txt installs (tools/setup.sh), so nothing
# is fetched and the versions are the ones the tests use.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check (ruff.toml)
        entry: python3 -m ruff check --force-exclude
        language: system
        types_or: [python, pyi]
        files: ^(tools|host|tests|platforms)/
      - id: ruff-format
        name: ruff format --check
        entry: python3 -m ruff format --check --force-exclude
        language: system
        types_or: [python, pyi]
        files: ^(tools|host|tests|platforms)/
      - id: mypy
        name: mypy (pyproject.toml's [tool.mypy], the whole package)
        entry: python3 -m mypy
        language: system
        pass_filenames: false
        files: ^(host/|pyproject\.toml$)
      - id: clang-format
        name: clang-format --dry-run -Werror (.clang-format)
        entry: bash tools/clang_format_check.sh
        language: system
        files: ^(firmware|tests/firmware|sim|tests/sim|tests/simavr|tools/simavr|tools/fuzz_firmware)/.*\.(c|h|cpp|hpp|cc|inc)$
