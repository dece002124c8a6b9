# `pre-commit install` once (pre-commit is in the test extra), then these run before each commit; `pre-commit run
# --all-files` runs them now. The same three commands as `make lint` and .ci/run, from the project's venv (`make
# setup`), over the whole project as pyproject.toml's [tool.ruff] and [tool.mypy] define it, not only the staged
# files: local hooks run by the system (`language: system`), since hook repositories cannot be fetched here.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: .venv/bin/ruff check
        language: system
        types_or: [python, pyi, toml]
        pass_filenames: false
      - id: ruff-format
        name: ruff format --check
        entry: .venv/bin/ruff format --check
        language: system
        types_or: [python, pyi, toml]
        pass_filenames: false
      - id: mypy
        name: mypy
        entry: .venv/bin/mypy
        language: system
        types_or: [python, pyi, toml]
        pass_filenames: false
