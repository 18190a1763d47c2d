# No logger (metrics.json / metrics.csv and image PNGs are still written by the callbacks).
{}
