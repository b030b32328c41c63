from services.grasp_planner.service import GraspPlannerService
from shared.service import run_service

if __name__ == "__main__":
    run_service(GraspPlannerService)
