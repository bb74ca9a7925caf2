//! Closed-loop tests of the controller with the model as the plant.
