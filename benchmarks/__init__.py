"""The benchmark suite (`interlock bench` / `make bench`): runs from a source checkout, not installed."""
