from services.ros2_bridge.service import Ros2BridgeService
from shared.service import run_service

if __name__ == "__main__":
    run_service(Ros2BridgeService)
