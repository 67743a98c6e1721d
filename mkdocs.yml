site_name: levitas
site_description: Composable blocks, a fast multi-rate scheduler and reproducible studies for signal-injection observers
repo_url: ""
docs_dir: docs
strict: true
theme:
  name: readthedocs
exclude_docs: |
  hooks.py
hooks:
  - docs/hooks.py
nav:
  - Home: index.md
  - Architecture: architecture.md
  - Block catalogue: catalogue.md
  - Gallery: gallery.md
  - Linearization, sampled-data models, Floquet: linearization.md
  - Compiled diagrams and the cache: compiler.md
  - The paper: paper.md
  - Baselines: baselines.md
  - Replaying a recording: replay.md
  - The sensorless scheme: sensorless.md
  - The sensorless loop at a sample rate: digital.md
  - Robustness: robustness.md
  - Probing frequency and amplitude (claim 5): probing.md
  - The rig in simulation: rig.md
  - API:
      - blocks: api/blocks.md
      - systems: api/systems.md
      - systems.bridge: api/bridge.md
      - paper's blocks and systems: api/maglev.md
      - studies: api/studies.md
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            heading_level: 2
markdown_extensions:
  - toc:
      permalink: true
