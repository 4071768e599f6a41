site_name: simloc + FusionLoc
site_description: Synthetic RGB-D datasets in the 7-Scenes layout with Kinect v1 depth, and FusionLoc with its depth baselines
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Rendering: rendering.md
  - Sensors: sensors.md
  - Scenes: scenes.md
  - Dataset format: format.md
  - Output folders and bad inputs: robustness.md
  - Exporting to other tools:
      - Overview: export/index.md
      - ACE and DSAC*: export/ace.md
      - TUM RGB-D: export/tum.md
      - COLMAP: export/colmap.md
      - kapture: export/kapture.md
  - fusionloc: fusionloc.md
  - Training: training.md
  - Depth-quality study: study.md
  - Synthetic then real: synthetic-then-real.md
  - Real recordings: real-recordings.md
  - A real recording: real-recording.md
  - Benchmarks: benchmarks.md
  - Development: development.md
  - Testing: testing.md
  - API reference:
      - simloc: api/simloc.md
      - fusionloc: api/fusionloc.md

# Result tables kept beside their figures; linked from the pages, not in the navigation.
not_in_nav: |
  fusionloc/demo_report.md
  study/*.md
  twins/*.md
  real/*.md
  real/views/*.md
  real/views/compare/*.md
  training/*.md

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
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 3
            members_order: source
            filters: ["!^_"]
            docstring_style: google
            show_signature_annotations: true
            separate_signature: true
