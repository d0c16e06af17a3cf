"""Paths that the lint tests check (never .venv, build, install or log)."""

import os

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

LINT_PATHS = [
    os.path.join(REPO_ROOT, name)
    for name in ('preisach_ff', 'test', 'scripts', 'launch', 'docs', 'setup.py')
    if os.path.exists(os.path.join(REPO_ROOT, name))
]
