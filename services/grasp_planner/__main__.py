from shared.threads import limit_threads

limit_threads()  # before numpy, scipy and torch start their thread pools

from services.grasp_planner.allocator import keep_working_memory  # noqa: E402

keep_working_memory()  # before the first large array

from services.grasp_planner.service import GraspPlannerService  # noqa: E402
from shared.service import run_service  # noqa: E402

if __name__ == "__main__":
    run_service(GraspPlannerService)
