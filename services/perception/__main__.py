from services.perception.service import PerceptionService
from shared.service import run_service

if __name__ == "__main__":
    run_service(PerceptionService)
