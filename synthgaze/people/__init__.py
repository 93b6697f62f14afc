"""The people: mannequin identities and bodies, their skeleton and posing, and what they do
(gaze, arms, activities)."""
