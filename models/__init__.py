"""MJCF models of mamtp (installed as the package ``mamtp.models``)."""
