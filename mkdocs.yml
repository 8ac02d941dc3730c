site_name: bee-sitl
site_description: >-
  Software-in-the-loop stack for bio-inspired, optic-flow-only drone navigation
  (JSBSim, MAVLink, Zenoh, PPO, SHAP).
docs_dir: docs
site_dir: build/site
strict: true
# the generator of reference/cli.md (gen-files runs it), not a page or a file of the site
exclude_docs: |
  gen_cli_reference.py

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
  # reference/cli.md, written at build time from the argparse parsers (cannot drift from --help)
  - gen-files:
      scripts:
        - docs/gen_cli_reference.py
  # The API reference from the docstrings. They are prose (no Google/NumPy sections), so they
  # are not parsed: rendered as Markdown as written. Undocumented exported names (constants,
  # dataclass fields) are shown too, with their values; underscored names are not.
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: null
            show_source: false
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            signature_crossrefs: true
            show_if_no_docstring: true
            filters: ["!^_"]

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The paper's experiment:
      - Experiment and results: experiment.md
      - "Attention: SHAP": attention.md
      - Tunnels and camera: world.md
      - The airframe: airframe.md
      - The bee's own law: laws.md
  - The flight stack:
      - Sim, autopilot and onboard process: flight-stack.md
      - The simulated autopilot: autopilot.md
      - What crosses Zenoh: frames.md
  - Real firmware:
      - ArduPilot's SITL flying our world: ardupilot.md
      - "PX4: fly over OFFBOARD, our world as its simulator": px4.md
  - Flow from pictures:
      - Flow from pictures: image-flow.md
      - A camera node for a real vehicle: flow-node.md
  - "Agents for a real vehicle: latency, noise": field.md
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
  - Reference:
      - Command line: reference/cli.md
      - API:
          - tunnels: reference/api/tunnels.md
          - vehicle: reference/api/vehicle.md
          - bee_sitl.env: reference/api/env.md
          - bee_sitl.task: reference/api/task.md
          - bee_sitl.camera: reference/api/camera.md
