import os

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
