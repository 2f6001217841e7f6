import rerun as rr


def pytest_configure(config):
    rr.set_strict_mode(True)
