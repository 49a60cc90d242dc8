# The API reference, generated from the docstrings: `make docs` builds it into docs/_build/
# with --strict, so a broken cross-reference or a docstring that names a parameter the
# signature lacks fails the build (and CI, which runs it after the tests).
site_name: pglab API reference
site_description: Policy-gradient reinforcement learning from exact theory to deep continuous control
docs_dir: docs/pages
# Outside docs_dir: mkdocs refuses a site_dir inside it.
site_dir: docs/_build
use_directory_urls: false

theme:
  name: material
  features:
    - navigation.sections
    - toc.follow

markdown_extensions:
  - admonition
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          # Static analysis (griffe): the reference builds without importing pglab or JAX.
          paths: [src]
          options:
            docstring_style: google
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            signature_crossrefs: true
            filters: ["!^_"]
            docstring_options:
              # The theory lab's jitted functions take untyped array arguments whose
              # shapes their docstrings give; a documented parameter the signature lacks
              # still fails the build.
              warn_missing_types: false

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Overview: index.md
  - pglab (train, load, evaluate): api.md
  - Exported policies: policy.md
  - Agent and loop configs: configs.md
  - Environments: envs.md
  - Tuned settings: hyperparams.md
  - Results: results.md
  - Theory lab: theory.md
