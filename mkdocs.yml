site_name: formationkit
site_description: >-
  Formation control of multi-vehicle systems: rigidity and persistence, distributed and
  adaptive laws, estimators and a JAX closed-loop simulator (after Guler 2015).
docs_dir: docs
# docs/_ext holds the docs build's griffe extension, not pages
exclude_docs: |
  _ext/
# `make docs` builds into site/ (git-ignored); --strict turns every warning into a failure.
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences
  # the tutorials include the repository's own files (examples/plugin/...), so the page
  # shows exactly the file the tests run
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

# docs/_ext/registered_parts.py: the laws', plants' and solvers' tables of
# scenario-format.md, made from their declarations (<!-- registered: laws --> markers)
hooks:
  - docs/_ext/registered_parts.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            # docs/_ext, each file's docstring says more: the docstrings' reST roles
            # (:func:`...`) as links, the __init__ equinox generates for its Modules, and one
            # type per name in a shared numpydoc entry (`dim, method:`), in this order
            extensions:
              - docs/_ext/sphinx_roles.py:SphinxRoles
              - docs/_ext/equinox_init.py:EquinoxInit
              - docs/_ext/shared_parameters.py:SharedParameters
            docstring_style: numpy
            show_source: false
            heading_level: 2
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            filters: ["!^_"]

validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

nav:
  - Home: index.md
  - Architecture: architecture.md
  - Tutorials:
      - Your own law: tutorials/own-law.md
      - Your own vehicle: tutorials/own-vehicle.md
      - Your own sensor: tutorials/own-sensor.md
      - A law in your robot's loop: tutorials/robot-loop.md
  - Scenarios and runs:
      - Scenario files: scenario-format.md
      - Sweep files: sweep-format.md
      - Deployment effects and experiments: deployment.md
      - Comparing the chapter-3 laws: compare.md
      - What a run costs: performance.md
      - Gradients through a run: gradients.md
      - One process per agent (deploy): deploy.md
      - Logs for robotics tools (MCAP): mcap.md
  - Thesis chapters:
      - Station keeping (chapter 5): station-keeping.md
      - Range-only unicycles (chapter 6): range-only.md
      - Quadrotors (Crazyflies): quadrotors.md
  - Reference:
      - Equations -> code: equations.md
      - Notation: notation.md
  - API:
      - graphs: api/graphs.md
      - dynamics: api/dynamics.md
      - sensing: api/sensing.md
      - control: api/control.md
      - estimation: api/estimation.md
      - sim: api/sim.md
      - scenarios: api/scenarios.md
      - sweep: api/sweep.md
      - analysis: api/analysis.md
      - registry, variables, errors: api/registry.md
