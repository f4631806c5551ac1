nav:
  - index.md
  - simulation.md
  - plant.md
  - parts.md
  - closed_loops.md
  - studies.md
  - output.md
  - more.md
  - glob: "*.md"
    ignore_no_matches: true
