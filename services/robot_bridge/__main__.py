from services.robot_bridge.service import RobotBridgeService
from shared.service import run_service

if __name__ == "__main__":
    run_service(RobotBridgeService)
