"""One function per paper figure or table; each returns a matplotlib Figure or a DataFrame."""
