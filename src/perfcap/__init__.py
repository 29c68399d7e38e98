"""perfcap: marker-less human performance capture from multi-view silhouettes."""

__version__ = "0.1.0"
