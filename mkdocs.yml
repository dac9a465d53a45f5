site_name: taigran
site_description: 2-D granular molecular dynamics in Taichi
docs_dir: docs
# docs/hooks.py adds the generated pages (scenes.md, cli.md) from docs/gen_pages.py.
hooks:
  - docs/hooks.py
exclude_docs: |
  *.py
  __pycache__/
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            show_source: false
            show_root_heading: true
            members_order: source
            docstring_style: sphinx
            show_signature_annotations: true
            separate_signature: true
            filters: ["!^_"]
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn
nav:
  - Home: index.md
  - Quick start: quickstart.md
  - The model: MODEL.md
  - Contact laws: contacts.md
  - Scenes: scenes.md
  - Command line: cli.md
  - Experiments:
      - experiments.md
      - Strength map: STRENGTH.md
      - Reproduction report: REPRODUCTION.md
  - Outputs: outputs.md
  - Sweeps and clusters: sweeps.md
  - Speed: speed.md
  - Robustness: robustness.md
  - Checks and accuracy: checks.md
  - Reproducibility: reproducibility.md
  - Architecture: ARCHITECTURE.md
  - Python API: api.md
