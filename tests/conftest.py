import os

import matplotlib

matplotlib.use("Agg")
os.environ.setdefault("MPLBACKEND", "Agg")

# pytester for the plugin's own tests; the plugin itself, where tiltalloc is not installed
# (an installed tiltalloc registers it under this same name, and then this is a no-op)
pytest_plugins = ["pytester", "tiltalloc.pytest_plugin"]
