"""The sportsreg command line (placeholder, grows below)."""


def main(argv=None):
    return 0
