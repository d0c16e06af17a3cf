## rosdoc2 configuration (https://docs.ros.org builds package docs with rosdoc2):
## the Sphinx project is docs/ (see docs/conf.py); `make docs` builds the same pages.
type: 'rosdoc2 config'
version: 1
---
settings:
  python_source: 'preisach_ff'
  always_run_doxygen: false
  enable_breathe: false
  enable_exhale: false
builders:
  - sphinx:
      name: 'preisach_ff'
      sphinx_sourcedir: 'docs'
      output_dir: ''
