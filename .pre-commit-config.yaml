# pre-commit hooks, all local: they run the ruff and mypy of the active virtual environment
# (pip install -e ".[test]" pre-commit; pre-commit install), so no hook repository is fetched.
# Configuration of both tools: pyproject.toml.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check --force-exclude
        language: system
        types_or: [python, pyi]
        require_serial: true
      - id: ruff-format
        name: ruff format --check
        entry: ruff format --check --force-exclude
        language: system
        types_or: [python, pyi]
        require_serial: true
      - id: mypy
        name: mypy
        entry: mypy  # the files and settings of [tool.mypy]: the whole package, not the staged files
        language: system
        types_or: [python, pyi]
        pass_filenames: false
        require_serial: true
