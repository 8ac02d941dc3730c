site_name: bee-sitl
site_description: >-
  Software-in-the-loop stack for bio-inspired, optic-flow-only drone navigation
  (JSBSim, MAVLink, Zenoh, PPO, SHAP).
docs_dir: docs
site_dir: build/site
strict: true

# A page left out of the navigation, or a link to a page or anchor that does not exist, is a
# warning, and --strict (make docs, make test) turns warnings into a failed build.
validation:
  omitted_files: warn
  not_found: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - search.highlight
    - content.code.copy

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.details

plugins:
  - search

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The paper's experiment:
      - Experiment and results: experiment.md
      - Tunnels and camera: world.md
      - The airframe: airframe.md
      - The bee's own law: laws.md
  - The flight stack:
      - Sim, autopilot and onboard process: flight-stack.md
      - The simulated autopilot: autopilot.md
      - What crosses Zenoh: frames.md
  - Real firmware: ardupilot.md
  - Flow from pictures:
      - Flow from pictures: image-flow.md
      - A camera node for a real vehicle: flow-node.md
  - Recording and Foxglove: recording.md
  - Scale:
      - Ray: cluster.md
      - Many vehicles, one router: router.md
  - Reliability and security: reliability.md
  - Benchmarks: benchmarks.md
  - Architecture:
      - The rooms: architecture.md
      - Design notes: design-notes.md
  - Contributing: contributing.md
