# Optional: `pip install pre-commit && pre-commit install` runs these before each commit.
# Local hooks only (they use the ruff installed with ".[test]"), so nothing is fetched.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check --force-exclude
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format
        entry: ruff format --force-exclude
        language: system
        types: [python]
