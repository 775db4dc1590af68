"""Tables (Markdown, CSV, LaTeX) and figures of the paper."""
