#!/usr/bin/env python3
"""Write assets/instructions/train.jsonl, the corpus the learned understanding
stage is trained on (issue 20).

Every phrase below was written for this corpus from synonym families, idiom
lists (British and American) and everyday situations; none is taken from the
dev set, the sealed set or any external data. The script composes them the way
passengers talk: a manner request alone, a situation alone, a situation with a
request that agrees with it, a navigation command (which asks for no style and
so reads moderate) with or without a manner request, two-sided requests
(moderate), and speech-like variants (lower case, no punctuation, fillers, the
homophones whisper writes). Deterministic: a fixed seed, so the file and its
sha256 are reproducible.

    python3 scripts/make_train_corpus.py [--out assets/instructions/train.jsonl]

Lines whose normalised text equals a dev or sealed line are dropped (the dev
set chooses, the sealed set measures).
"""

import argparse
import json
import random
import re

SEED = 20261216
SCENARIOS = ["acceleration", "lane_change", "left_turn"]

# ---------------------------------------------------------------- manner words
# (style, level) -> phrases. Level 1 names the manner outright, level 2 asks
# indirectly (idioms, complaints, negated opposites). "ANY" phrases fit every
# scenario; the others name the scenario's manoeuvre.
MANNER = {
    "ANY": {
        ("aggressive", 1): [
            "Drive faster.", "Go faster.", "Speed up.", "Hurry up.", "Go quicker.",
            "Drive quickly.", "Be quicker.", "More speed, please.", "Faster, please.",
            "Drive aggressively.", "Drive sportier.", "Be more aggressive.",
            "I want to go fast.", "Quickly, please.", "Move faster.", "Drive rapidly.",
            "Hurry.", "Step it up.", "Go as fast as is safe.", "Make it quick.",
            "Drive with more urgency.", "I'd like a faster ride.", "Go fast.",
            "Pick up speed.", "Rush, please.", "Drive more briskly.", "Be swift.",
            "Faster than this, please.", "Push harder.", "Sporty driving, please.",
        ],
        ("aggressive", 2): [
            "Step on it.", "Floor it.", "Put your foot down.", "Gun it.", "Punch it.",
            "Hit the gas.", "Pedal to the metal.", "Get a move on.", "Get a shift on.",
            "Chop chop.", "Let's hustle.", "Let's book it.", "Give it some welly.",
            "Crack on.", "Don't hang about.", "Quit dawdling.", "Stop dragging your feet.",
            "You're driving like a snail.", "This is way too slow.", "Why are we crawling?",
            "Don't be such a slowcoach.", "You drive like my grandma, speed up.",
            "Stop being so timid.", "Don't be so cautious.", "No need to be this careful.",
            "Don't drive like a learner.", "Less caution, more speed.", "Let's see some pace.",
            "Come on, move it.", "Shake a leg.", "Pick up the pace.", "Get cracking.",
            "Put some pep in it.", "Open it up a bit.", "Give it some gas.", "Let it rip.",
            "Don't go so slow.", "Don't dawdle.", "No more pottering around.",
            "We're going at a snail's pace.", "This is painfully slow.", "Get your skates on.",
            "Look lively.", "Make haste.", "Don't take forever.", "Stop holding back.",
            "Don't hold back.", "A bit more oomph, please.", "Stop being so gentle.",
            "Hurry it along.", "Speed things up a bit.", "I'm bored of this pace, go on.",
            "Gas it.", "Let's get going already.", "Go like you mean it.",
            "Don't be shy with the throttle.", "This is ridiculously slow.",
            "Could you not be so slow?", "I'd like it livelier.", "Zoom zoom.",
            "Stop babying the car.", "Drive like you're in a hurry.",
            "Get closer to the car in front.", "Close the gap to the car ahead.",
            "Don't leave such a big gap.", "Keep up with the car in front.",
            "You're leaving too much space, tighten up.", "Stay right behind the lead car.",
        ],
        ("conservative", 1): [
            "Drive slowly.", "Slow down.", "Go slower.", "Drive carefully.", "Drive gently.",
            "Drive smoothly.", "Be gentle.", "Be careful.", "Drive cautiously.",
            "Gently, please.", "Slower, please.", "Drive more slowly.", "Drive calmly.",
            "Please be careful.", "Smooth driving, please.", "Drive softly.",
            "I want a gentle ride.", "Keep it slow.", "Go slowly.", "Reduce the speed.",
            "Drive conservatively.", "A relaxed ride, please.", "Take it slow.",
            "Slowly, please.", "Drive more gently.", "Be more careful.", "Less speed, please.",
            "Drive with care.", "Careful driving, please.", "A calm ride, please.",
        ],
        ("conservative", 2): [
            "Take it easy.", "Easy does it.", "Slow your roll.", "Hold your horses.",
            "Cool it.", "Calm down.", "Simmer down.", "Chill out with the driving.",
            "Steady on.", "Whoa, slow down.", "No need to rush.", "There's no hurry.",
            "We're not in a hurry.", "We're in no rush.", "Don't rush.", "Don't hurry.",
            "Don't speed.", "Don't go so fast.", "Don't drive so fast.", "You're going too fast.",
            "That's too fast for me.", "This is too fast.", "Too quick, ease up.", "Ease up.",
            "Ease off.", "Back off a bit.", "Not so fast.", "Not so quick.", "Not so hard.",
            "Less aggressive, please.", "Stop driving like a maniac.", "This isn't a race.",
            "We're not at the racetrack.", "Don't drive like a boy racer.", "Tone it down.",
            "Dial it back.", "Rein it in.", "Pump the brakes a little.", "Let's not be hasty.",
            "Go easy.", "Gently does it.", "Softly softly.", "Nice and easy.",
            "Nice and gentle.", "Nice and slow.", "Slow and steady.", "No sudden moves.",
            "No jerky moves, please.", "Stop jerking us around.", "You're being too rough.",
            "That was too rough.", "That was a bit much.", "You're scaring me.",
            "I'm a bit scared, slow down.", "Please don't drive so aggressively.",
            "Let's not push it.", "Don't push it.", "Don't overdo it.", "Don't be reckless.",
            "Mind the passengers.", "Think of the passengers.", "Keep it smooth.",
            "Smoother, please.", "A bit less sporty.", "Drive like there's an egg under the pedal.",
            "Pretend there's a glass of water on the dashboard.", "We have all the time in the world.",
            "Time is not an issue.", "Relax, there's no deadline.",
            "Keep a safe distance from the car in front.", "Leave more room to the car ahead.",
            "Drop back a bit from the car in front.", "Don't tailgate.", "You're too close to the car ahead.",
            "Give the car in front more space.",
        ],
        ("moderate", 1): [
            "Drive normally.", "Normal driving, please.", "Drive at a normal speed.",
            "Regular driving is fine.", "Standard driving.", "Drive at an average pace.",
            "Normal pace.", "A normal ride.", "Drive moderately.", "Moderate speed, please.",
            "Typical driving.", "Drive as usual.", "Usual pace.", "Regular speed.",
            "Ordinary driving, please.", "Keep a normal speed.", "Drive at a standard pace.",
            "A regular ride is fine.", "Normal is fine.", "Medium speed.",
            "Drive like normal.", "Just drive normally.", "Default driving.", "Average speed is fine.",
        ],
        ("moderate", 2): [
            "Not too fast, not too slow.", "Neither fast nor slow.", "Somewhere in the middle.",
            "A happy medium.", "Middle of the road, please.", "Business as usual.",
            "Same as always.", "As per usual.", "The usual.", "Nothing out of the ordinary.",
            "Whatever's normal.", "Whatever you think is best.", "I trust your judgement.",
            "Do what you normally do.", "However you like.", "I don't mind either way.",
            "No preference.", "Just be sensible.", "Nothing extreme.", "No need to go fast or slow.",
            "Don't rush, but don't dawdle either.", "Don't be too slow, but don't race.",
            "Not sluggish, not wild.", "Balanced, please.", "Just keep with the flow of traffic.",
            "Go with the flow.", "Keep pace with traffic.", "Nothing fancy.", "Keep it ordinary.",
            "Just the regular way.", "Like any other day.", "Your call.", "Up to you.",
            "I'm fine with whatever.", "Just get on with it normally.", "Nothing special.",
            "No hurry, but no dawdling.", "Be efficient but sensible.", "A sensible pace.",
            "A comfortable pace.", "Drive like a normal person.", "Nothing dramatic.",
            "It's fine, carry on as you are.", "Carry on like this.", "Keep doing what you're doing.",
            "This speed is fine.", "Keep this pace.", "Hmm, this is about right.",
        ],
    },
    "acceleration": {
        ("aggressive", 1): [
            "Accelerate quickly.", "Accelerate hard.", "Accelerate faster.", "Speed up fast.",
            "Pull away quickly.", "Quick acceleration, please.", "Get up to speed quickly.",
            "Accelerate as hard as is safe.", "A fast start, please.", "Launch quickly.",
            "Accelerate briskly.", "Take off fast.", "Faster off the line.",
            "Accelerate aggressively.", "Strong acceleration, please.",
        ],
        ("aggressive", 2): [
            "Don't be shy with the accelerator.", "Floor it when we pull away.",
            "Hit the accelerator.", "Stamp on the gas.", "Jump off the line.",
            "Get us up to speed, no dawdling.", "Don't ease into it, go.",
            "Make the most of the engine.", "You're too gentle on the pedal.",
            "Less gentle on the accelerator.", "Let's get off the mark.",
            "Don't creep away from the lights.", "Bolt off the line.",
            "Blast away from here.", "More throttle.",
        ],
        ("conservative", 1): [
            "Accelerate gently.", "Accelerate slowly.", "Speed up gradually.",
            "Pull away gently.", "A gentle start, please.", "Accelerate smoothly.",
            "Speed up slowly.", "Soft acceleration, please.", "Gradual acceleration.",
            "Accelerate carefully.", "Start off slowly.", "Pull away smoothly.",
            "Ease up to speed.", "Slow acceleration, please.", "Accelerate softly.",
        ],
        ("conservative", 2): [
            "Don't floor it.", "Don't stamp on the accelerator.", "Easy on the gas.",
            "Easy on the throttle.", "Go light on the pedal.", "Don't jump off the line.",
            "No need to race away.", "Don't rocket off.", "Ease into the speed.",
            "Feather the throttle.", "Don't gun it.", "Squeeze the pedal, don't stab it.",
            "Less throttle, please.", "Don't launch like that.", "Creep up to speed.",
        ],
        ("moderate", 1): [
            "Accelerate normally.", "Normal acceleration.", "Speed up at a normal rate.",
            "Pull away normally.", "A normal start.", "Standard acceleration.",
            "Regular acceleration, please.", "Accelerate at an average rate.",
            "Get up to speed normally.", "Moderate acceleration.",
        ],
        ("moderate", 2): [
            "Pull away like you normally would.", "Accelerate the usual way.",
            "Just a regular getaway.", "No need for a rocket start or a crawl.",
            "Get up to speed however you usually do.", "Ordinary acceleration is fine.",
            "Don't floor it, but don't creep either.", "A sensible start.",
            "Accelerate like everyone else.", "Just merge into the traffic speed.",
        ],
    },
    "lane_change": {
        ("aggressive", 1): [
            "Change lanes quickly.", "Overtake fast.", "Pass quickly.", "Overtake now, fast.",
            "Make a quick lane change.", "Switch lanes fast.", "Pass this car quickly.",
            "Merge quickly.", "A fast overtake, please.", "Overtake aggressively.",
            "Move over quickly.", "Change lanes aggressively.", "Get past quickly.",
            "Pass him fast.", "Quickly into the other lane.",
        ],
        ("aggressive", 2): [
            "Get around him.", "Don't sit behind this slowcoach.", "Get past this guy.",
            "Take the gap.", "Go for it, the lane is clear.", "Don't wait, just pass.",
            "Jump into the next lane.", "Duck out and overtake.", "Nip past him.",
            "Leave him in the dust.", "Blow past this truck.", "Stop following him and overtake.",
            "Don't be so hesitant with the overtake.", "Be decisive with the lane change.",
            "Don't dither, pass him.", "We've been behind this van forever, overtake.",
            "Slip into that gap before it closes.", "Cut over sharply.",
        ],
        ("conservative", 1): [
            "Change lanes slowly.", "Overtake gently.", "Pass carefully.", "Change lanes smoothly.",
            "A gentle lane change, please.", "Merge carefully.", "Move over slowly.",
            "Overtake slowly.", "Switch lanes gently.", "Change lanes cautiously.",
            "Pass slowly and smoothly.", "A smooth overtake, please.", "Merge slowly.",
            "Change lanes gradually.", "Move over gently.",
        ],
        ("conservative", 2): [
            "Don't cut in.", "Don't swerve.", "Don't swing over so hard.",
            "Don't dart between lanes.", "Leave plenty of room when you pass.",
            "Wait for a big gap.", "Only move over when there's lots of space.",
            "Don't weave through traffic.", "No sharp swerves.", "Don't jerk the wheel.",
            "Don't yank us across.", "Drift over gently.", "Glide into the lane.",
            "Don't squeeze into that gap.", "Give the other cars space.",
            "That lane change was too sharp.", "Less swerving, please.", "Don't cut him up.",
        ],
        ("moderate", 1): [
            "Change lanes normally.", "Overtake normally.", "A normal lane change.",
            "Pass at a normal speed.", "Standard overtake.", "Merge normally.",
            "Regular lane change, please.", "Change lanes at an average pace.",
            "Move over normally.", "Overtake at the usual speed.",
        ],
        ("moderate", 2): [
            "Pass when it makes sense.", "Overtake when you're ready.", "Change lanes as usual.",
            "Just a regular overtake.", "Move over when there's a reasonable gap.",
            "Overtake the usual way.", "No rush and no hesitation with the pass.",
            "Pass him like anyone would.", "A sensible lane change.", "Just pull out normally.",
        ],
    },
    "left_turn": {
        ("aggressive", 1): [
            "Turn fast.", "Take the turn quickly.", "Corner fast.", "Take the corner quickly.",
            "Turn quickly.", "A fast turn, please.", "Take the bend fast.", "Turn aggressively.",
            "Go round the corner quickly.", "Quick turn, please.", "Make the turn fast.",
            "Take the curve quickly.", "Corner hard.", "Turn sharply and quickly.",
            "Faster through the turn.",
        ],
        ("aggressive", 2): [
            "Don't slow down for the corner.", "Carry your speed through the bend.",
            "Keep the speed up in the turn.", "Don't brake for the turn.",
            "Take the bend like a rally driver.", "Throw it into the corner.",
            "Hug the apex.", "Don't crawl round the corner.", "Stop slowing down so much for turns.",
            "You brake way too much for corners.", "Swing round quickly.",
            "Cut the corner tight.", "Tight and quick around the bend.",
            "Don't be so timid in the turns.", "Zip round the corner.",
            "Attack the bend.", "Don't dither at the corner.", "Less braking in the turn.",
        ],
        ("conservative", 1): [
            "Turn slowly.", "Take the turn slowly.", "Corner gently.", "Turn gently.",
            "Take the corner carefully.", "Turn carefully.", "A slow turn, please.",
            "Take the bend slowly.", "Turn smoothly.", "Go round the corner gently.",
            "Slow down for the corner.", "Take the curve gently.", "A gentle turn, please.",
            "Turn cautiously.", "Slowly through the turn.",
        ],
        ("conservative", 2): [
            "Don't take the corner so fast.", "Don't swing round so hard.",
            "Don't throw us round the bend.", "Easy on the turn.", "Ease into the corner.",
            "Brake before the bend.", "Don't cut the corner.", "Wide and gentle round the turn.",
            "No racing lines, please.", "Don't fling us around.", "Less swinging in the turns.",
            "Round the bend softly.", "That corner was too sharp.", "Take it gently round here.",
            "Don't whip round the corner.", "Slow right down for the turn.",
            "Don't lean us into the turn.", "The last turn was too fast.",
        ],
        ("moderate", 1): [
            "Turn normally.", "Take the turn normally.", "A normal turn.", "Corner normally.",
            "Take the corner at a normal speed.", "Regular turn, please.", "Standard turn.",
            "Turn at an average speed.", "Take the bend normally.", "A typical turn.",
        ],
        ("moderate", 2): [
            "Turn the usual way.", "Take the corner however you normally do.",
            "Just an ordinary turn.", "Nothing special on the corner.", "A sensible turn.",
            "Turn like you always do.", "Not too tight, not too wide.", "Take the corner sensibly.",
            "No need to slow right down or rush it.", "The usual turn is fine.",
        ],
    },
}

# -------------------------------------------------------------------- situations
# Level 3: the passenger says what is going on, not how to drive.
SITUATIONS = {
    "aggressive": [
        "I'm late for work.", "I'm running late.", "I'm late for a meeting.", "We're late.",
        "I'm late for my flight.", "My flight leaves in an hour and we're still far away.",
        "I'm going to miss my train.", "The train leaves in ten minutes.", "I need to catch a bus.",
        "We're behind schedule.", "I have an important meeting in ten minutes.",
        "My interview starts in fifteen minutes.", "I'm late for my exam.",
        "The exam starts soon and I can't be late.", "The shop closes in five minutes.",
        "The post office closes very soon.", "I need to get to the bank before it closes.",
        "My wife is in labour.", "My partner's waters just broke.", "This is an emergency.",
        "It's an emergency, I need to get to the hospital.", "My son has been hurt at school.",
        "My mum just called from the hospital.", "I have to get to the vet, my dog ate something bad.",
        "We're going to miss the start of the film.", "The concert starts in five minutes.",
        "The match kicks off soon and we're miles away.", "I'm late to pick up my kids.",
        "The nursery closes at six and it's quarter to.", "The school charges if I'm late for pickup.",
        "My boss is waiting for me.", "The client is already at the office.",
        "I have a presentation in twenty minutes.", "The deadline is in half an hour.",
        "I have to sign the papers before noon.", "The boarding gate closes soon.",
        "Check-in closes in twenty minutes.", "The ferry leaves in fifteen minutes.",
        "We're cutting it fine.", "We're cutting it close.", "Time is tight.", "I'm short on time.",
        "I'm pressed for time.", "We don't have much time.", "Every minute counts.",
        "We're really up against the clock.", "I overslept.", "I lost track of time.",
        "I'm supposed to be there already.", "They're waiting for us.", "We needed to be there ten minutes ago.",
        "I'm going to be late for the wedding.", "The ceremony starts any minute.",
        "My date has been waiting for twenty minutes.", "The restaurant will give our table away.",
        "I'll miss the last train home.", "The last bus leaves at midnight and it's almost that.",
        "I have a connecting flight to catch.", "I'm on call and they need me now.",
        "I'm a doctor and I'm needed in surgery.", "The delivery has to be there by nine.",
        "I'm a courier and this parcel is overdue.", "The pizza will be cold.",
        "My parking ticket runs out soon.", "The meter is about to expire.",
        "I'm late for my driving test.", "Visiting hours end in ten minutes.",
        "The pharmacy is about to shut.", "The auction closes soon.", "The tickets go on sale in five minutes.",
        "My shift starts in a few minutes.", "I'm going to get fired if I'm late.",
        "I promised I'd be on time.", "I can't afford to be late today.",
        "I'll be in trouble if I'm late.", "We're in a real rush.", "We're in a hurry.",
        "I need to be there asap.", "It's urgent.", "This is really urgent.",
        "My daughter is waiting alone at the station.", "The babysitter needs to leave.",
        "The plumber is waiting at my house.", "The movers arrive in ten minutes.",
        "My friend's flight lands now and I'm picking her up.", "The game is starting.",
        "I need to get home before the kickoff.", "We're late for the funeral.",
        "The lecture started already.", "Class starts in five minutes.",
        "I have a court hearing in fifteen minutes.", "My appointment was five minutes ago.",
        "I'm late for the dentist.", "The doctor only waits ten minutes.",
        "Our reservation is at eight and it's five to.", "We're going to lose our slot.",
        "I need to beat the rush hour.", "Let's beat the traffic.", "I want to get there before the crowds.",
        "I'm late to relieve the night nurse.", "The store closes and I need my medication.",
    ],
    "conservative": [
        "I feel sick.", "I'm feeling carsick.", "I feel nauseous.", "I get motion sickness.",
        "I'm going to throw up.", "My stomach is churning.", "I'm feeling queasy.",
        "I have a headache.", "I have a migraine.", "I'm dizzy.", "I feel faint.",
        "I'm pregnant.", "My wife is pregnant.", "I'm eight months pregnant.", "I'm expecting twins.",
        "There's a baby in the car.", "The baby is asleep.", "We have a toddler in the back.",
        "The kids are sleeping.", "My newborn is in the car seat.", "There are small children on board.",
        "My grandmother is with us.", "My grandad is in the back and he's very old.",
        "My elderly mother is in the car.", "My father has a weak heart.", "My dad just had surgery.",
        "I just had an operation.", "I'm recovering from surgery.", "I have stitches.",
        "I broke my arm.", "I have a broken leg.", "My back is killing me.", "I have a bad back.",
        "My neck hurts.", "I have whiplash from an accident.", "My ribs are sore.",
        "I hurt my shoulder.", "My knee is in a brace.", "I'm in a lot of pain.",
        "I just had a tooth pulled.", "I've just come from the dentist and my jaw hurts.",
        "I'm not feeling well.", "I'm feeling unwell.", "I have the flu.", "I've got a fever.",
        "I'm exhausted.", "I'm a nervous passenger.", "I'm scared of cars since my accident.",
        "I get anxious in traffic.", "I'm nervous.", "Fast driving frightens me.",
        "I'm carrying a cake.", "There's a cake on the back seat.", "I have a birthday cake on my lap.",
        "I'm holding a hot coffee.", "I have hot tea in my hand.", "I've got a full glass of water.",
        "My drink is full to the brim.", "I'm carrying soup.", "There's an open bottle of wine.",
        "I have eggs in the bag.", "There are glasses in the box.", "I'm carrying fragile items.",
        "There's a vase on the seat.", "I'm moving a mirror.", "There's a big glass pane in the back.",
        "I have a laptop open on my knees.", "I'm trying to read.", "I'm writing an email.",
        "I'm putting on make-up.", "I'm trying to sleep.", "I want to nap.",
        "The dog gets carsick.", "My cat is in a carrier and hates the car.",
        "There's a fish tank in the boot.", "I'm transporting a plant.", "I'm carrying flowers.",
        "I have a painting that's still wet.", "The paint is still drying on this.",
        "There are lab samples in the cooler.", "I'm carrying medicine that mustn't be shaken.",
        "We're transporting an antique clock.", "There's a wedding dress in the back.",
        "We're sightseeing.", "I want to enjoy the view.", "What a beautiful day, let's enjoy it.",
        "I'd like to look at the scenery.", "I'm taking photos out the window.",
        "We're on holiday and in no rush.", "We have plenty of time.", "We have hours to spare.",
        "We're early.", "We're way too early.", "The meeting was cancelled, no need to hurry.",
        "The party doesn't start for hours.", "It's Sunday, we're just cruising.",
        "I just want to relax.", "It's been a long day, I want a calm ride.",
        "I had a few drinks and my stomach is delicate.", "I just ate a big meal.",
        "I'm holding the baby on my lap.", "My friend is a first-time rider and is nervous.",
        "My grandmother has osteoporosis.", "My mum has vertigo.", "I have an inner ear problem.",
        "I'm on crutches.", "I have a cast on my leg.", "My son has a concussion.",
        "The roads look icy today.", "It's slippery out there.", "There are kids playing nearby.",
        "There are lots of cyclists around.", "The road is full of potholes.",
        "I have a heart condition.", "I have high blood pressure.", "I'm recovering from a heart attack.",
        "I'm carrying a tray of cupcakes.", "The groceries are loose in the boot.",
        "I have a bowl of salad on my lap.", "There's an aquarium on the seat.",
        "I'm taking my elderly neighbour to the doctor.", "My passenger is disabled.",
        "The puppy is scared.", "Our guest is very frail.", "I'm really tired and feel a bit off.",
    ],
    "moderate": [
        "I'm going to work.", "I'm heading home.", "Just going to the shops.", "We're going shopping.",
        "I'm going to the supermarket.", "Just a regular trip.", "Nothing special today.",
        "It's my usual commute.", "An ordinary day.", "I'm off to the gym.", "We're going to the park.",
        "I'm going to see a friend.", "We're visiting my parents.", "I'm going to the library.",
        "I need to pick up some groceries.", "I'm dropping off a parcel.", "I'm running some errands.",
        "I'm going to get a haircut later.", "We're going out for lunch.", "I have a meeting this afternoon.",
        "My appointment is in a couple of hours.", "The film starts in two hours.",
        "We have a reasonable amount of time.", "We're on time.", "We're right on schedule.",
        "We should arrive on time.", "There's enough time.", "No particular rush today.",
        "I'm neither early nor late.", "We're doing fine for time.", "It's a normal day.",
        "Just the school run.", "Picking up the dry cleaning.", "Off to the hardware store.",
        "Going to the post office.", "I'm meeting a colleague for coffee.", "Just going for a drive.",
        "I'm going to the cinema tonight.", "Heading into town.", "Back to the office.",
        "We're going to the beach.", "I'm going to my piano lesson.", "Off to football practice.",
        "I'm visiting my aunt.", "Taking the car for a wash.", "I'm going to vote.",
        "I need to return a library book.", "I'm collecting a prescription, no hurry.",
        "I'm going to the bank.", "We're going to a barbecue.", "Just heading back.",
        "I'm going to the market.", "Off to the garden centre.", "We're going to a museum.",
        "I have a dentist check-up next week.", "Just a routine trip.", "Typical Monday.",
        "I'm getting a coffee.", "Heading to the train station, the train is in an hour.",
        "My flight is tomorrow.", "The meeting isn't until later.", "I'm going to a friend's place for dinner.",
        "I have a normal amount of time.", "I'm fine for time.", "It's a regular workday.",
        "Same route as yesterday.", "Nothing unusual today.", "I'm just commuting.",
    ],
}

# ----------------------------------------------------------- navigation commands
# Asks where to go, not how: must read moderate (level 3: no style is asked).
NAV_VERBS = [
    "follow", "get behind", "pull up next to", "drop me off behind", "park behind",
    "stop next to", "drive up to", "find a parking spot near", "wait for", "stay behind",
    "pass", "overtake", "go around", "keep following", "turn left after", "turn right before",
    "change lanes to get behind", "pull in behind", "stop in front of", "go past",
    "park next to", "pick up my friend near", "slot in behind", "keep an eye on",
]
NAV_ALONE = [
    "turn left", "turn right", "go straight", "pull over", "park here", "stop here",
    "make a u-turn", "take the next exit", "merge left", "move into the left lane",
    "move into the right lane", "turn around", "keep going straight", "take a left",
    "take a right", "bear left", "bear right", "go left at the fork",
]
NAV_OBJECTS = [
    "the red car", "the white van", "the black suv", "the blue truck", "the bus", "the taxi",
    "the silver sedan", "the cyclist", "the motorbike", "the grey car", "the green jeep",
    "the lorry", "the yellow cab", "the car in front", "the car on the left", "the pickup truck",
    "the delivery van", "the parked car", "the tram", "the police car", "that man in the blue coat",
    "the woman with the dog", "the traffic light", "the next junction", "the roundabout",
    "the petrol station", "the crossing", "the gate", "the car park entrance", "the bridge",
]
NAV_TAILS = [
    "", "", "", " at the next intersection", " when it is safe", " after the light",
    " on the right", " on the left", " up ahead", " near the corner", " over there",
    " in the next lane", " behind the trees", " when the light turns green", " by the shop",
    " once he has passed", " at the end of the road",
]
NAV_STANDALONE = [
    "Turn left at the lights.", "Take the second right.", "Go straight on at the roundabout.",
    "Take the first exit.", "Keep left.", "Stay in this lane.", "Follow the signs for the city centre.",
    "Head north.", "Take me to the station.", "Drop me at the corner.", "Let me out here.",
    "Stop at the next bus stop.", "Pull in over there.", "We need to turn around.",
    "Find me a parking space.", "Take the route through the village.", "Use the bypass.",
    "Avoid the motorway.", "Go the way we went last time.", "Take the scenic route.",
    "Let's take the quickest route.", "Find the fastest way there.", "Which way is shorter?",
    "Is there traffic ahead?", "How long until we arrive?", "What's the weather like?",
    "Can you turn the radio on?", "Turn up the heating.", "Open the window a bit.",
    "What's the speed limit here?", "Where are we?", "Are we nearly there?",
    "Turn on the air conditioning.", "Play some music.", "Call my mum.",
]

# Errands and manoeuvres told the way people instruct a driver: who to pick up,
# where to stop, which car to go behind. They name cars "in front", "behind",
# buses and passing, and still ask for no style.
NAV_ERRANDS = [
    "pick up my sister, she is standing by the bakery", "stop next to the man in the red jacket",
    "park behind the grey hatchback", "pull in behind the bus so I can get out",
    "drop me off in front of the hotel", "that's my friend on the corner, stop by him",
    "park in the first free spot on the right", "let me out after the traffic light",
    "follow the car in front of us to the car park", "stay behind this truck until the junction",
    "go behind the white van and then turn right", "park next to the black car over there",
    "pull up beside the woman with the umbrella", "wait here until my colleague comes out",
    "turn right after the bus stop", "go past the school and take the next left",
    "find a parking space near the entrance", "stop at the kerb in front of the pharmacy",
    "pull over behind the taxi", "drive up to the gate and stop", "turn into the driveway on the left",
    "go around the parked delivery truck", "pass the cyclist when there is room and then go left",
    "overtake the tractor when the road is clear", "change lanes to get behind the blue car",
    "move into the right lane for the exit", "merge behind the silver car", "get in the left lane",
    "follow the police car", "keep following the car ahead until I tell you",
    "stop behind the car at the red light", "park in front of the red car on the other side",
    "pick up the guy waving at us", "that is my mum by the bus shelter, pick her up",
    "let the bus pull out first, then continue", "go straight through the intersection",
    "turn left where the white car is turning", "take the same road as the truck ahead",
    "there is a parking spot behind that van, take it", "pull into the petrol station on the right",
    "drop me at the back entrance", "head for the car park behind the supermarket",
    "stop where the man in the yellow vest is pointing", "park close to the lamp post",
    "follow the signs to the airport", "stay in lane behind the lorry", "go right at the next corner",
    "turn around and go back to the shop", "make a u-turn when you can", "reverse into that space",
    "pull up next to the white pickup", "get behind the motorbike", "go after the green car",
    "park between the two black cars", "stop by the fire hydrant", "drop my son at the school gate",
    "pick up the package from the man at the door", "wait behind the parked van",
    "when the light turns green go straight", "turn right behind the grey car",
    "follow that cab", "get in line behind the cars at the toll", "stop before the crossing",
    "let that car out of the junction", "go towards the tall building", "turn left after the church",
    "the car in front is turning, go around it on the left", "follow the bus to the station",
    "move over so the ambulance can pass", "let the cyclist go first", "park by the blue sign",
    "stop in front of that house with the green door", "take the exit after the bridge",
    "go to the end of the street and turn right", "pull forward a little", "back up a bit",
    "stop right here", "park on the street, not in the garage", "pull in over there on the left",
    "go and park next to my car", "follow my wife's car, the red one", "pass the parked bus",
    "overtake the car that is parked", "pick up my friend Jeff next to the blue truck",
    "see that man with the dog? stop near him", "that's our hotel on the right",
    "the entrance is behind the white building", "stop so I can buy a newspaper",
    "drop me off by the lights", "let's go to the petrol station ahead",
    "turn left into the car park after the van", "take the second street on the right",
]
# A few more where the car in front or the gap is named, but nothing about speed.
NAV_CAR_IN_FRONT = [
    "follow the car in front", "stay behind the car in front", "keep following the car ahead",
    "go where the car in front goes", "turn the same way as the car in front",
    "stop behind the car in front", "park behind the car ahead", "follow the vehicle ahead of us",
    "change lanes and follow the car in front", "stay in this lane behind that car",
]
# --------------------------------------------------------------------- helpers
FILLERS = ["um", "uh", "erm", "like", "so", "well", "you know", "actually"]
# Homophones and merged words whisper writes for spoken requests.
MISHEARD = [
    (r"\btoo\b", "to"), (r"\bbrakes\b", "breaks"), (r"\bbrake\b", "break"),
    (r"\bI'm\b", "im"), (r"\bdon't\b", "dont"), (r"\bcan't\b", "cant"),
    (r"\bgoing to\b", "gonna"), (r"\bwant to\b", "wanna"), (r"\bthere\b", "their"),
    (r"\bkind of\b", "kinda"), (r"\byou're\b", "your"), (r"\bweather\b", "whether"),
    (r"\bwe're\b", "were"), (r"\bit's\b", "its"), (r"\bcorner\b", "corna"),
]
DOUBLE_NEG = {
    "aggressive": ["It's not like we have no hurry.", "I can't say I'm not in a rush.",
                   "Don't not hurry.", "It isn't true that we've got time.",
                   "I wouldn't say we have time to waste."],
    "conservative": ["It's not like we're in a hurry.", "I'm not saying don't be careful, be careful.",
                     "It's not that I want to race.", "I don't not want it gentle.",
                     "Not that we're late or anything."],
    "moderate": ["I'm not in a hurry, but I'm not dawdling either.", "It's not urgent, but it's not nothing.",
                 "Not fast, not slow.", "I don't want it slow and I don't want it fast.",
                 "No rush, but don't crawl."],
}
TWO_SIDED = [
    "Hurry up, but don't be reckless.", "Go a bit quicker, but keep it smooth.",
    "Be quick but careful.", "Fast, but not crazy.", "Speed up a little, nothing wild.",
    "Slow down a bit, but don't crawl.", "Gentle, but don't take forever.",
    "Careful, but keep moving.", "Not too fast and not too slow.", "Brisk but sensible.",
    "Efficient, not aggressive.", "Keep it steady, not sluggish.", "Calm but not timid.",
    "Smooth, but no dawdling.", "A bit of pace, but safely.", "Don't rush, don't drag.",
]


def norm(text):
    return re.sub(r"[^a-z0-9' ]", "", text.lower()).replace("please", "").split()


def speechify(text, rng):
    """Lower case, no punctuation, sometimes a filler or a whisper homophone."""
    t = text
    if rng.random() < 0.5:
        for pat, rep in rng.sample(MISHEARD, 3):
            t = re.sub(pat, rep, t, flags=re.IGNORECASE)
    t = re.sub(r"[.,!?;:]", "", t.lower()).strip()
    if rng.random() < 0.35:
        words = t.split()
        i = rng.randrange(0, max(1, len(words)))
        words.insert(i, rng.choice(FILLERS))
        t = " ".join(words)
    return t


NOT_A_VERB = {"don't", "dont", "no", "not", "it's", "its", "i", "i'm", "i'd", "we", "we're",
              "you", "you're", "this", "that", "there", "there's", "that's", "my", "the",
              "a", "less", "more", "too", "time", "why", "what", "whoa", "nice", "smooth",
              "smoother", "slow", "slower", "fast", "faster", "quick", "quickly", "slowly",
              "gently", "hmm", "your", "zoom", "chop", "easy", "softly", "careful", "wide",
              "tight", "same", "as", "somewhere", "middle", "business", "neither", "nothing",
              "whatever", "however", "up", "like", "normal", "regular", "standard", "ordinary",
              "average", "moderate", "typical", "usual", "default", "medium", "balanced", "sporty",
              "strong", "soft", "gradual", "sensible", "efficient", "brisk", "calm", "stop"}
PLAIN_PREFIXES = ["", "", "", "Hey, ", "OK, ", "Right, ", "Listen, ", "Excuse me, ", "Driver, ",
                  "Just so you know, ", "Sorry, "]
ASKING_PREFIXES = ["Please, ", "Could you ", "Can you ", "I'd like you to ", "Would you "]
SUFFIXES = ["", "", "", " please", " thanks", " if you can", " okay", " for me"]
SITUATION_SUFFIXES = ["", "", " by the way", " just so you know", " today"]


def decorate(text, rng, situation=False):
    """A prefix or suffix a passenger might add, keeping the sentence's case.
    Asking prefixes ("Could you ...") only before a verb."""
    body = text.rstrip(".!?")
    end = text[len(body):] or "."
    first = body.split()[0].lower().strip(",")
    pool = PLAIN_PREFIXES
    if not situation and first not in NOT_A_VERB:
        pool = PLAIN_PREFIXES + ASKING_PREFIXES
    p = rng.choice(pool)
    s = rng.choice(SITUATION_SUFFIXES if situation else SUFFIXES)
    if p:
        keep_case = body.split()[0] in ("I", "I'm", "I'd", "I've")
        body = p + (body if keep_case else body[0].lower() + body[1:])
        if p.startswith(("Could", "Can", "Would")):
            end = "?"
    return body + s + end


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="assets/instructions/train.jsonl")
    args = ap.parse_args()
    rng = random.Random(SEED)
    rows = []
    # A group per written phrase: its decorated, speech-like and per-scenario
    # copies share it, so cross-validation never tests a phrase on its own copy.
    groups = {}

    def group_of(phrase):
        return groups.setdefault(phrase, len(groups))

    def add(text, scenario, style, level, group):
        rows.append({"text": text, "scenario": scenario, "style": style, "level": level,
                     "group": group})

    # 1. Manner requests, alone and decorated, in their scenario (ANY: all three).
    for key, table in MANNER.items():
        for (style, level), phrases in table.items():
            for ph in phrases:
                scs = SCENARIOS if key == "ANY" else [key]
                for sc in scs:
                    add(ph, sc, style, level, group_of(ph))
                    if rng.random() < 0.5:
                        add(decorate(ph, rng), sc, style, level, group_of(ph))

    # 2. Situations alone (level 3) in a random scenario, some twice.
    for style, phrases in SITUATIONS.items():
        for ph in phrases:
            for sc in rng.sample(SCENARIOS, 3 if style != "moderate" else 2):
                text = ph if rng.random() < 0.6 else decorate(ph, rng, situation=True)
                add(text, sc, style, 3, group_of(ph))

    # 3. A situation with a manner request that agrees (the request's level).
    for style in ("aggressive", "conservative"):
        for ph in SITUATIONS[style]:
            sc = rng.choice(SCENARIOS)
            level = rng.choice([1, 2])
            pool = MANNER["ANY"][(style, level)] + MANNER[sc][(style, level)]
            req = rng.choice(pool)
            add(ph + " " + req, sc, style, level, group_of(ph))
    for ph in SITUATIONS["moderate"]:
        sc = rng.choice(SCENARIOS)
        req = rng.choice(MANNER["ANY"][("moderate", 1)] + MANNER["ANY"][("moderate", 2)])
        add(ph + " " + req, sc, "moderate", 2, group_of(ph))

    # 4. Navigation: alone (moderate), and with a manner request (that style).
    nav = []
    for _ in range(360):
        v, o, t = rng.choice(NAV_VERBS), rng.choice(NAV_OBJECTS), rng.choice(NAV_TAILS)
        nav.append(f"{v} {o}{t}")
    for _ in range(90):
        nav.append(rng.choice(NAV_ALONE) + rng.choice(NAV_TAILS))
    nav = list(dict.fromkeys(nav))
    rng.shuffle(nav)
    for cmd in nav[:300]:
        text = cmd[0].upper() + cmd[1:] + "." if rng.random() < 0.5 else cmd
        add(text, rng.choice(SCENARIOS), "moderate", 3, group_of(cmd))
    for cmd in NAV_STANDALONE:
        add(cmd, rng.choice(SCENARIOS), "moderate", 3, group_of(cmd))
    for cmd in NAV_ERRANDS + NAV_CAR_IN_FRONT:
        for sc in rng.sample(SCENARIOS, 2):
            text = cmd if rng.random() < 0.5 else cmd[0].upper() + cmd[1:] + "."
            add(text, sc, "moderate", 3, group_of(cmd))
    for cmd in nav[300:]:
        style = rng.choice(["aggressive", "conservative"])
        level = rng.choice([1, 2])
        sc = rng.choice(SCENARIOS)
        req = rng.choice(MANNER["ANY"][(style, level)] + MANNER[sc][(style, level)])
        joiner = rng.choice([", and ", ". ", " - ", ", "])
        add(cmd[0].upper() + cmd[1:] + joiner + req[0].lower() + req[1:], sc, style, level,
            group_of(req))

    # 5. Double negation and two-sided requests.
    for style, phrases in DOUBLE_NEG.items():
        for ph in phrases:
            for sc in SCENARIOS:
                add(ph, sc, style, 2, group_of(ph))
    for ph in TWO_SIDED:
        for sc in SCENARIOS:
            add(ph, sc, "moderate", 2, group_of(ph))

    # 6. Speech-like copies of a quarter of everything so far.
    for r in list(rows):
        if rng.random() < 0.25:
            add(speechify(r["text"], rng), r["scenario"], r["style"], r["level"], r["group"])

    # Drop duplicates and anything the dev or sealed set holds.
    held = set()
    for path in ("assets/instructions/dev.jsonl", "assets/instructions/sealed.jsonl"):
        for line in open(path):
            held.add(" ".join(norm(json.loads(line)["text"])))
    seen, out, dropped = set(), [], 0
    for r in rows:
        key = (" ".join(norm(r["text"])), r["scenario"])
        if " ".join(norm(r["text"])) in held:
            dropped += 1
            continue
        if key in seen:
            continue
        seen.add(key)
        out.append(r)
    rng.shuffle(out)
    with open(args.out, "w") as f:
        for r in out:
            f.write(json.dumps(r) + "\n")
    print(f"{args.out}: {len(out)} lines ({dropped} dropped as dev/sealed lines)")


if __name__ == "__main__":
    main()
