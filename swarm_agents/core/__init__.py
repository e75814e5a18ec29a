"""Pure per-robot algorithm core: rows, tree, QP, C-ADMM, the agent state machine. No I/O, no clocks."""
