site_name: hierflat
site_description: Hierarchical planning and control of flat systems via approximate simulation and feedback linearization
repo_url: null
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  font: false
  features:
    - navigation.sections
    - search.highlight
    - content.code.copy
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.details
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            members_order: source
            heading_level: 2
hooks:
  - docs/hooks/gallery.py
exclude_docs: |
  hooks/
nav:
  - Home: index.md
  - Getting started: getting_started.md
  - Concepts:
      - Feedback linearization and prolongation: concepts/linearization.md
      - The abstraction: concepts/abstraction.md
      - Simulation functions and the bound (7): concepts/bound.md
      - "The interface and R: min_gamma or zero_lag": concepts/interface.md
      - Two or three levels: concepts/hierarchies.md
      - Robust bounds: robust_bounds.md
      - Certified planning among obstacles: reach_avoid.md
      - How hierflat is built: architecture.md
  - How-to guides:
      - Scenarios in YAML: howto/scenarios.md
      - Sweeps, locally or on a Dask cluster: howto/sweeps.md
      - Export a controller as C: export_c.md
      - Read a report: howto/reports.md
      - Designs as files: design_file_format.md
      - The quadrotor's simulation functions: simulation_functions.md
  - Gallery:
      - gallery/index.md
      - Quadrotor (the paper): gallery/paper_quadrotor.md
      - Bicycle: gallery/bicycle.md
      - Car with a trailer: gallery/car_trailer.md
      - Planar arm: gallery/planar_arm.md
      - Magnetic levitation: gallery/maglev.md
      - Hovercraft: gallery/hovercraft.md
      - Planar VTOL: gallery/pvtol.md
      - Unicycle: gallery/unicycle.md
      - Flexible joint: gallery/flexible_joint.md
  - API reference:
      - The top level: api/index.md
      - Models and linearization: api/models.md
      - Design: api/design.md
      - Planning: api/planning.md
      - Hierarchies and simulation: api/simulation.md
      - Experiments: api/experiments.md
      - Robust bounds: api/robust.md
      - C export: api/export.md
      - Errors: api/errors.md
  - Changelog: changelog.md
