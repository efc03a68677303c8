"""Training of the DSN (``dsnvo train``): its options (:mod:`.config`, torch-free), data and
augmentation (:mod:`.samples`, :mod:`.sparse`), losses (:mod:`.losses`, :mod:`.photometric`) and
the loop (:mod:`.loop`)."""
