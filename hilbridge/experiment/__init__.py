"""The paper's experiment: desired trajectory, closed-loop runs, metrics, report and figures."""
