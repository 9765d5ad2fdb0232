"""The shared data model: bus records (:mod:`.samples`), their wire form (:mod:`.wire`),
topic names (:mod:`.topics`), the in-process bus (:mod:`.bus`) and the estimator's one
entry point for every product path (:mod:`.pipeline`)."""
