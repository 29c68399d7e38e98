# The environment every rule runs in: perfcap itself, installed from this checkout.
channels:
  - conda-forge
dependencies:
  - python>=3.11
  - pip
  - pip:
      - -e ../..
