site_name: rllib-moore
site_description: Multi-task reinforcement learning with MOORE on Ray RLlib
docs_dir: docs
site_dir: site
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            show_source: false
            docstring_style: google
            members_order: source
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
# The report folders' pages are linked from the claims table, not listed in the nav.
not_in_nav: |
  results/*/
validation:
  omitted_files: info
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
  not_found: warn
nav:
  - Home: index.md
  - Getting started:
      - Commands: usage.md
      - The YAML file: yaml.md
      - YAML reference: yaml-reference.md
      - Python API: python-api.md
  - Methods: methods.md
  - Algorithms and settings: algorithms.md
  - Environments: environments.md
  - Result keys: result-keys.md
  - Experiments and reports: experiments.md
  - Results:
      - Overview: results-overview.md
      - Claims and reports: results/README.md
  - Speed:
      - The fast paths: speed.md
      - Benchmarks: benchmarks.md
  - Scale-out and the GPU kit: scale-out.md
  - Reliability: reliability.md
  - The authors' settings: authors_settings.md
  - Layout: layout.md
  - API reference: api.md
