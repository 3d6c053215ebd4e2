"""Tables and figures made from runs: Markdown helpers, the ablation, fidelity and scaling
tables, the image benchmarks' figure."""
