"""placeholder"""


def read_part(ds, wanted):
    return None
