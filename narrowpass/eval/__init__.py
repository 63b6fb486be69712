"""The evaluation harness: policies, the Table-1 metrics and the table."""
