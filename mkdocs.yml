site_name: needlejax
site_description: Model, simulate, differentiate and plan bevel-tip needle insertion in moving tissue, in JAX.
repo_url: https://github.com/needlejax/needlejax
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
  palette:
    - scheme: default
      primary: indigo

nav:
  - Getting started: index.md
  - The model: model.md
  - The needle in 3D: model3d.md
  - Rollouts, batches and gradients: rollouts.md
  - Scenario files: scenarios.md
  - The command line: cli.md
  - The planner: planner.md
  - The optimizer: optimizer.md
  - Under uncertainty: uncertainty.md
  - Tissue from images: images.md
  - Extending needlejax: extending.md
  - Notebooks:
      - The model: notebooks/01_model_tour.ipynb
      - Planning in moving tissue: notebooks/02_planning_in_moving_tissue.ipynb
      - Gradients and entry choice: notebooks/03_gradients_and_entry_choice.ipynb
      - The needle in 3D: notebooks/04_needle_in_3d.ipynb
      - Planning in 3D: notebooks/05_planning_in_3d.ipynb
      - Under uncertainty: notebooks/06_uncertainty.ipynb
  - Gallery: gallery.md
  - Benchmarks: benchmarks.md
  - Changelog: changelog.md
  - API reference: api.md

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences

plugins:
  - search
  - mkdocs-jupyter:
      # The docs build executes the notebooks; the tests build without (nbmake runs them once).
      execute: !ENV [NEEDLEJAX_DOCS_EXECUTE, true]
      include_source: true
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            heading_level: 3
            members_order: source
            separate_signature: true
            docstring_options:
              warn_missing_types: false
              warn_unknown_params: false  # Module and dataclass fields: griffe sees no __init__
