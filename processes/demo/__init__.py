"""A tiny demo session: a 1 kHz signal generator and a job that measures what reaches it."""
