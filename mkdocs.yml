site_name: mcapfuse
site_description: KITTI to MCAP with Foxglove schemas, and LiDAR-camera fusion metrics for any recording
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.superfences
nav:
  - Home: index.md
  - Convert KITTI: convert.md
  - Fuse: fuse.md
  - Metrics: metrics.md
  - Anomalies and the report: anomaly.md
  - Calibration alignment and drift: calibration.md
  - Degrade: degrade.md
  - Evaluate: evaluate.md
  - Viewer and live: viewer.md
  - Fleets: fleets.md
  - Object storage: storage.md
  - Performance: performance.md
  - Design and contract: design.md
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
