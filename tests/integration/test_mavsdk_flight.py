"""SITL issue acceptance: the real MAVSDK v4 client flies the real SITL over real UDP."""
from tests.integration.mavsdk_mission import check_mission, fly_mission


def test_that_mavsdk_discovers_arms_takes_off_flies_offboard_and_lands(sitl_factory):
    with sitl_factory("--instance", "2", "--no-zenoh"):
        log = fly_mission(14542)
    check_mission(log)
