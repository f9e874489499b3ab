"""The shipped scenes (``*.toml``), installed as ``cabbage.scenes`` so that the app's scene
library finds them in any installation, not only in a checkout of the repository."""
