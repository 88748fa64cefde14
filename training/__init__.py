"""Training side: synthetic data, labels, datasets, losses, trainer, evaluator. Never imported by service/."""
