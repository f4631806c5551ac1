nav:
  - index.md
  - Using nwmr:
      - commands.md
      - scenarios.md
      - sweep_specs.md
      - tune_specs.md
      - metrics.md
      - keys.md
      - devices.md
  - The package:
      - architecture.md
      - sections.md
      - performance.md
      - development.md
  # pages added by other work (schemes, tuning, robustness, ...) land here by themselves
  - glob: "*.md"
    ignore_no_matches: true
  - API reference: api
