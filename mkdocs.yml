site_name: gridvision
site_description: Vision-based absolute orientation encoder for spherical joints (US 5,319,577)
repo_name: gridvision
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  hooks/
hooks:
  - docs/hooks/roles.py
theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
markdown_extensions:
  - tables
  - admonition
  - attr_list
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
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 3
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: false
            merge_init_into_class: true
            show_if_no_docstring: false
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
# The nav lists only pages that exist (mkdocs build --strict fails on a missing one). Pages of
# other branches go in where their comment says: docs/live.md (Tutorials and User guide),
# docs/protection.md and docs/limit.md (User guide, after Integrity),
# docs/contributing-mutation.md (Contributing).
nav:
  - Home: index.md
  - Tutorials:
      - A synthetic design study: tutorials/design-study.md
      - A real rig, from print to inspection: tutorials/real-rig.md
      - The motor: tutorials/motor.md
      # - The live encoder: live.md
  - User guide:
      - Set-up and first run: guide/setup.md
      - Rendering a dataset: guide/rendering.md
      - Printing the pattern: guide/pattern.md
      - Recovering orientation: guide/recovering.md
      - Comparing with a truth: guide/comparing.md
      - Inspecting what recovery sees: guide/inspecting.md
      - Calibrating a rig: guide/calibrating.md
      - Benchmarking a design: guide/benchmarking.md
      - Design sweeps: guide/sweeps.md
      - Scaling out: guide/scaling.md
      - Cluster runs with your paths: cluster-paths.md
      - Integrity and the hostile corpus: guide/integrity.md
      - Protection levels on a real rig: protection.md
      - The physical limit: limit.md
      - Incremental encoder and fusion: guide/incremental.md
      - Motor and closed loop: guide/motor.md
      - The live encoder: live.md
      - Measured figures: guide/figures.md
      - Speed on one core: guide/speed.md
      - How the renderers work: guide/renderers.md
      - Dependencies, and why: guide/dependencies.md
      - Sources: guide/sources.md
  - Reference:
      - Parameters: params.md
      - File schemas: schema.md
      - Conventions: conventions.md
      - Command line: cli.md
  - Derivations:
      - Errata of the seeds: derivations.md
      - The spherical motor: motor.md
  - API:
      - gridvision.core: api/core.md
      - gridvision.rig: api/rig.md
      - gridvision.io: api/io.md
      - gridvision.motion: api/motion.md
      - gridvision.render: api/render.md
      - gridvision.encoder: api/encoder.md
      - gridvision.calibrate: api/calibrate.md
      - gridvision.live: api/live.md
      - gridvision.limit: api/limit.md
      - gridvision.incremental: api/incremental.md
      - gridvision.motor: api/motor.md
      - gridvision.tools: api/tools.md
      - gridvision.cli: api/cli.md
  - Contributing:
      - Contributing: contributing.md
      - Mutation testing: contributing-mutation.md
      - Trust notes (issue 21): trust-notes.md
