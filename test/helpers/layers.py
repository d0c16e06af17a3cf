"""
The package's layers and their modules, as the layout, lint and docs tests walk them.

Shared by ``test_package_layout``, ``test_mypy`` and ``test_doc_names``.
"""

import os

from lint_paths import REPO_ROOT

#: The layers, lowest first: a module may import its own layer and those before it.
LAYERS = ('core', 'experiment', 'io', 'ros', 'app')
#: Layers below ``ros``: importable with rclpy (and every ROS Python package) blocked.
ROS_FREE = ('core', 'experiment', 'io')


def package_modules():
    """Yield ``(layer, dotted module name, path)`` of every module of a layer, subpackages too."""
    for layer in LAYERS:
        for root, folders, files in os.walk(os.path.join(REPO_ROOT, 'preisach_ff', layer)):
            folders[:] = sorted(f for f in folders if f != '__pycache__')
            package = os.path.relpath(root, REPO_ROOT).replace(os.sep, '.')
            for name in sorted(files):
                if name.endswith('.py'):
                    module = f'{package}.{name[:-3]}'.replace('.__init__', '')
                    yield layer, module, os.path.join(root, name)
