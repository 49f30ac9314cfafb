site_name: DA-RNN toolkit
site_description: Synthetic RGB-D scenes, DA-RNN and KinectFusion in PyTorch, and the DA-RNN paper's experiments
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features: [navigation.sections, content.code.copy]
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - admonition
  - pymdownx.superfences
validation:
  links:
    anchors: warn
nav:
  - Overview: index.md
  - Commands: commands.md
  - Command-line reference:
      - scenegen: cli/scenegen.md
      - darnn-bench: cli/darnn-bench.md
  - Dataset format: dataset.md
  - Datasets in public layouts: datasets.md
  - The protocol: protocol.md
  - Asset library: assets.md
  - Rendering: rendering.md
  - Networks: networks.md
  - KinectFusion: kinfu.md
  - Results: results.md
  - Speed and memory: benchmarks.md
  - Tests: tests.md
  - Repository layout: layout.md
