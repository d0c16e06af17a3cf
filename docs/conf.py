"""
Sphinx configuration of the preisach_ff manual (``make docs``).

The layout is rosdoc2's (``rosdoc2.yaml`` at the package root points its Sphinx
builder here): rosdoc2 execs this file inside its own wrapping ``conf.py``, adds
autodoc, intersphinx, the Read the Docs theme and MyST, and runs ``sphinx-apidoc``
over the package.  The API pages here are generated from the package itself
(``preisach-api``), so the ones ``sphinx-apidoc`` writes are left out.
"""

import os
import re
import sys

import catkin_pkg.package


def _source_dir():
    """Return this file's directory, also when rosdoc2 execs it from its wrapping conf.py."""
    here = os.path.dirname(os.path.abspath(__file__))
    if not os.path.isfile(os.path.join(here, '..', 'package.xml')):
        # rosdoc2's wrapping conf.py runs exec(open("<this file>").read())
        with open(__file__) as f:
            here = os.path.dirname(re.search(r'exec\(open\("(.+?)"\)', f.read()).group(1))
    return here


_HERE = _source_dir()
_ROOT = os.path.dirname(_HERE)
sys.path.insert(0, os.path.join(_HERE, '_ext'))
sys.path.insert(0, _ROOT)

_package = catkin_pkg.package.parse_package(os.path.join(_ROOT, 'package.xml'))

project = _package.name
author = ', '.join(m.name for m in _package.maintainers)
copyright = f'{author} ({", ".join(str(lic) for lic in _package.licenses)})'
release = _package.version
version = '.'.join(release.split('.')[:2])

extensions = [
    'preisach_docs',        # first: it adjusts napoleon before napoleon's setup
    'sphinx.ext.autodoc',
    'sphinx.ext.napoleon',
    'sphinx.ext.mathjax',
    # MathJax from the build, not from a CDN: a lab computer next to the actuator is
    # often offline (mathjax_path = _static/mathjax/tex-chtml.js, copied at the end)
    'sphinx-mathjax-offline',
    'myst_parser',
    'sphinx_rtd_theme',
]
source_suffix = {'.rst': 'restructuredtext', '.md': 'markdown'}
master_doc = 'index'
exclude_patterns = ['_build', 'figures/README*',
                    # sphinx-apidoc's pages under rosdoc2 (see the module docstring)
                    'modules.rst', 'preisach_ff.rst', 'preisach_ff.*.rst']
myst_enable_extensions = ['dollarmath', 'amsmath']
myst_heading_anchors = 3

# Every cross-reference must resolve: a stale ``preisach_ff.`` name fails the build.
nitpicky = True
# Targets outside this package that no inventory provides offline (intersphinx needs
# the network), and numpydoc's type vocabulary.
nitpick_ignore_regex = [
    (r'py:.*', r'(builtins\.)?(int|float|str|bool|dict|list|tuple|set|object|bytes|'
               r'callable|iterable|mapping|sequence|None|Exception|ValueError|'
               r'OSError|TypeError|KeyError|RuntimeError)'),
    (r'py:.*', r'(np|numpy|rclpy|rcl_interfaces|std_msgs|sensor_msgs|diagnostic_msgs|'
               r'builtin_interfaces|mcap|mcap_ros2|yaml|scipy|numba|matplotlib|'
               r'collections|dataclasses|typing|os|io|pathlib|argparse|logging|threading|'
               r'signal|subprocess|json|abc|datetime|time|enum|weakref)(\..*)?'),
    # numpydoc's literal sets ({'a', 'b'}) and phrases: never a name
    (r'py:.*', r"(.*\s.*|[{'].*|.*[}'])"),
    (r'py:.*', r'(array_like|array|arrays|ndarray|optional|shape|of|or|default|'
               r'positive|non-negative|n|callable|path-like|file|those)'),
    # instance attributes of the documented class (set in __init__, no entry of their own)
    (r'py:attr', r'[A-Za-z_]\w*'),
]

autodoc_default_options = {'members': True, 'undoc-members': True,
                           'member-order': 'bysource'}
autodoc_typehints = 'none'
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_rtype = False

html_theme = 'sphinx_rtd_theme'
html_title = f'{project} {release}'
html_theme_options = {'navigation_depth': 3}
html_static_path = []
