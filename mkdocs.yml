site_name: cladp-verify
site_description: Verify concurrent-learning approximate optimal regulation controllers on FMU plants
repo_url: ""
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
  font: false          # no web fonts: the built site works offline
nav:
  - Home: index.md
  - User guide: user-guide.md
  - Plants from FMI tools: plants.md
  - Scenario reference: scenario-reference.md
  - Results format: results-format.md
  - Verification engine: verification.md
  - Architecture: architecture.md
  - Performance: performance.md
  - Troubleshooting: troubleshooting.md
  - Development: development.md
  - Changelog: changelog.md
markdown_extensions:
  - footnotes
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences:       # mermaid diagrams (the layers in architecture.md)
      custom_fences:
        - name: mermaid
          class: mermaid
          format: !!python/name:pymdownx.superfences.fence_code_format
validation:
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn
