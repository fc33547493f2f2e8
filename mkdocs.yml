# The documentation site: the README as the home page, the pages of docs/, and an API
# reference generated from the public API's docstrings (mkdocstrings, read statically:
# nothing is imported). Build: pip install -e '.[docs]' && mkdocs build --strict
site_name: nats_jax
site_description: A JAX batch simulator for multi-agent active search (NATS and baselines)
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
hooks:
  - docs/site_hooks.py
exclude_docs: |
  site_hooks.py
  repro/
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
markdown_extensions:
  - tables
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
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: true
            separate_signature: true
nav:
  - Home: index.md
  - The model: model.md
  - Using it:
      - Sweeps at scale: sweeps.md
      - Studies at the simulator's speed: study.md
      - Performance: performance.md
      - Design choices: design_choices.md
      - Errors: errors.md
      - Troubleshooting: troubleshooting.md
      - Contributing: development.md
  - Results:
      - The paper's synthetic study: results/paper.md
      - Noise robustness: results/noise.md
      - NATS-exact: results/nats_exact.md
      - Region sensing: results/region.md
      - The field: results/field.md
      - Teams: results/teams.md
      - Moving targets: results/moving.md
      - Cost-aware lookahead (CAST): results/cast.md
      - A learned policy (PPO): results/learned.md
  - API reference:
      - Overview: reference/index.md
      - make and Env: reference/make.md
      - Environment (make_env): reference/env.md
      - Spec and Params: reference/types.md
      - Policies: reference/policies.md
      - Sensors: reference/sensing.md
      - Running cells: reference/runner.md
      - Aggregation: reference/aggregate.md
  - Changelog: changelog.md
