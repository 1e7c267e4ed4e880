# Local hooks only (nothing is downloaded): the checks scripts/test runs first, with the project's own
# pinned tools (.venv from scripts/setup, frontend/node_modules from npm ci). pre-commit install, then
# they run on each commit; pre-commit run --all-files runs them all.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff (lint)
        language: system
        entry: bash -c 'cd backend && ../.venv/bin/ruff check --quiet .'
        pass_filenames: false
        files: ^backend/
      - id: ruff-format
        name: ruff (format check)
        language: system
        entry: bash -c 'cd backend && ../.venv/bin/ruff format --check --quiet .'
        pass_filenames: false
        files: ^backend/
      - id: mypy
        name: mypy (type check)
        language: system
        entry: bash -c 'cd backend && ../.venv/bin/mypy'
        pass_filenames: false
        files: ^backend/.*\.py$|^backend/pyproject\.toml$
      - id: biome
        name: biome (studio lint)
        language: system
        entry: bash -c 'cd frontend && npm run --silent lint'
        pass_filenames: false
        files: ^frontend/
      - id: check-gen
        name: generated types up to date (npm run check-gen)
        language: system
        entry: bash -c 'cd frontend && npm run --silent check-gen'
        pass_filenames: false
        files: ^(shared/schemas|frontend/src/generated|frontend/scripts)/
