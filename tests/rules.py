"""A researcher's own sharing rule, plugged in with --algorithm rules:unanimous.

A MAV shares its own majority point only when all its replies agree; a MAV in doubt abstains, so
the swarm decides on the points of the MAVs that are sure.
"""

from geomav import Reply, Share, own_majority


def unanimous(mav: int, replies: list[Reply], sigma: float) -> Share:
    point, agreeing = own_majority(replies, sigma)
    if agreeing < len(replies):
        return Share([], "the replies disagree")
    return Share([Reply(-1, point)])
