"""Reading recordings and judging runs: history, results, the decision audit, the error models."""
