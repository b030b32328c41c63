from services.llm_reasoner.service import ReasonerService
from shared.service import run_service

if __name__ == "__main__":
    run_service(ReasonerService)
