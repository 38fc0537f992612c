"""placeholder"""
def check_sizes(scenario, duration_key=None):
    return None
