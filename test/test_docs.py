"""
The manual: `make docs` builds it nitpicky with warnings as errors, from the package.

The whole manual's builds (sphinx, rosdoc2: half a minute of CPU) are marker ``slow``
(in ``make test``, not ``make test-fast``); the probes of one small page are not.
"""

import os
import re
import subprocess
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(REPO, 'docs', '_ext'))
import preisach_docs  # noqa: E402
from preisach_ff.experiment import schema  # noqa: E402


def make_docs(src, out):
    return subprocess.run(['make', '-C', REPO, 'docs', f'DOCS_SRC={src}', f'DOCS_OUT={out}'],
                          capture_output=True, text=True, timeout=600)


#: One xdist worker takes the whole module (make test: --dist loadgroup): the built manual,
#: module-scoped, is made once.
pytestmark = pytest.mark.xdist_group('docs')


@pytest.fixture(scope='module')
def manual(tmp_path_factory):
    out = tmp_path_factory.mktemp('html')
    proc = make_docs(os.path.join(REPO, 'docs'), out)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out


def section_text(page, label):
    """Return the text of the page's section labelled ``label``, tags stripped."""
    html = page.read_text()
    html = html[html.index(f'id="{label}"'):]
    html = html[:html.find('<section', 1)] if '<section' in html[1:] else html
    return re.sub(r'\s+', ' ', re.sub(r'<[^>]+>', ' ', html))


@pytest.mark.slow
def test_every_parameter_of_every_node_is_in_the_reference(manual):
    page = manual / 'configuration.html'
    for node, params in schema.SCHEMAS.items():
        section = section_text(page, 'config-' + node.replace('_', '-'))
        for p in params:
            assert f' {p.name} ' in section, (node, p.name)
            if p.low is not None:
                assert f'{p.low:g},' in section, (node, p.name)
    assert '[1024, 2147483647]' in section_text(page, 'config-recorder')  # chunk_size


@pytest.mark.slow
def test_api_reference_documents_every_module(manual):
    html = (manual / 'api.html').read_text()
    for root, _, files in os.walk(os.path.join(REPO, 'preisach_ff')):
        for name in files:
            if name.endswith('.py') and name != '__init__.py':
                module = os.path.relpath(os.path.join(root, name[:-3]), REPO)
                assert f'id="module-{module.replace(os.sep, ".")}"' in html, module
    assert 'id="preisach_ff.core.preisach.PreisachModel"' in html


def test_a_parameter_added_to_the_schema_appears(monkeypatch):
    added = schema.Param('docs_probe', 'double', 2.5, 'a parameter the docs never named',
                         0.5, 7.0)
    monkeypatch.setitem(schema.SCHEMAS, 'compensator', schema.SCHEMAS['compensator'] + (added,))
    rows = {row[0]: row for row in preisach_docs.parameter_rows('compensator')}
    assert rows['docs_probe'][1:4] == ('double', '[0.5, 7]', '2.5')
    assert rows['docs_probe'][5] == 'a parameter the docs never named'


@pytest.mark.parametrize('target, fails', [('preisach_ff.core.density.uniform', False),
                                           ('preisach_ff.core.density.no_such', True),
                                           ('preisach_ff.density_helpers.uniform', True)])
def test_a_broken_reference_fails_the_build(tmp_path, target, fails):
    src = tmp_path / 'src'
    src.mkdir()
    (src / 'index.rst').write_text(
        'Probe\n=====\n\n.. automodule:: preisach_ff.core.density\n\n'
        f'See :func:`{target}`.\n')
    proc = make_docs(src, tmp_path / 'out')
    assert (proc.returncode != 0) == fails, proc.stdout + proc.stderr
    if fails:
        assert f'reference target not found: {target}' in proc.stdout + proc.stderr


@pytest.mark.slow
def test_rosdoc2_builds_the_same_pages(tmp_path):
    proc = subprocess.run(['make', '-C', REPO, 'docs-rosdoc2', f'ROSDOC2_OUT={tmp_path}'],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    out = tmp_path / 'docs_output' / 'preisach_ff'
    for page in ('index', 'configuration', 'nodes', 'api', 'python', 'viewers'):
        assert (out / f'{page}.html').is_file(), page
    assert 'stamp_timeout' in section_text(out / 'configuration.html', 'config-recorder')
    # the pages are ours, not sphinx-apidoc's
    assert not (out / 'modules.html').exists()


@pytest.mark.slow
def test_the_manual_reads_the_same_offline(manual):
    """No page loads a script or style from the network; the equations' MathJax is local."""
    pages = sorted(manual.rglob('*.html'))
    assert len(pages) > 10
    for page in pages:
        html = page.read_text()
        for tag, attribute in (('script', 'src'), ('link', 'href')):
            for ref in re.findall(rf'<{tag}\b[^>]*\b{attribute}="([^"]+)"', html):
                if tag == 'link' and not re.search(
                        rf'<link\b[^>]*\b{attribute}="{re.escape(ref)}"[^>]*rel="stylesheet"'
                        rf'|<link\b[^>]*rel="stylesheet"[^>]*\b{attribute}="{re.escape(ref)}"',
                        html):
                    continue                         # a hyperlink, not a resource
                assert not re.match(r'(https?:)?//', ref), (page.name, ref)
                path = (page.parent / ref.split('?')[0].split('#')[0]).resolve()
                assert path.is_file(), (page.name, ref)
    method = (manual / 'method.html').read_text()
    assert '_static/mathjax/tex-chtml.js' in method
    assert re.search(r'class="math[^"]*">\s*\\\[', method)   # display math for MathJax
    mathjax = manual / '_static' / 'mathjax'
    # the TeX input and HTML output MathJax takes, and the fonts it loads beside it
    assert (mathjax / 'tex-chtml.js').stat().st_size > 500_000
    assert list((mathjax / 'output' / 'chtml' / 'fonts' / 'woff-v2').glob('*.woff'))
