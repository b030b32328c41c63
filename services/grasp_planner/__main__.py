from shared.threads import limit_threads

limit_threads()  # before numpy, scipy and torch start their thread pools

from services.grasp_planner.service import GraspPlannerService  # noqa: E402
from shared.service import run_service  # noqa: E402

if __name__ == "__main__":
    run_service(GraspPlannerService)
